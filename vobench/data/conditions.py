"""Driving condition (day / rain / night) from a free-text scene description.

The rule (nuScenes descriptions are free text written by people, e.g. ``"Night, rain, parked
cars"``, ``"Rain, pedestrians"``, ``"Night, after rain"``):

* matching is **case-insensitive and whole-word** (``\\b`` boundaries), so ``"train station"``,
  ``"drain"`` or ``"knight"`` never match; ``rain``, ``rainy``, ``raining``, ``rainfall`` count as
  rain; ``night``, ``nighttime``, ``night-time`` count as night;
* ``"after rain"`` (wet roads, no rain falling) is its **own flag** ``after_rain`` and does *not*
  make the scene a rain scene; only another mention of rain does (``"after rain, rain again"``);
* **precedence: night wins over rain**. A ``"Night, rain"`` scene is condition ``"night"`` with
  ``flags["rain"] = True``: darkness dominates a camera's difficulty, and the paper's tables keep
  one condition per scene.

So ``condition`` is ``"night"`` if night is mentioned, else ``"rain"`` if rain (not just "after
rain") is mentioned, else ``"day"``. Compared with the common substring rule
(``'rain' in description.lower()``) this differs exactly on "after rain" and on words that only
contain the letters (train, drain, brain, Lorraine).
"""

from __future__ import annotations

import re

__all__ = ["condition_from_description", "CONDITION_FLAGS"]

#: Keys always present in the flags dict.
CONDITION_FLAGS = ("night", "rain", "after_rain")

_NIGHT = re.compile(r"\bnight(?:[- ]?time)?\b", re.IGNORECASE)
_AFTER_RAIN = re.compile(r"\bafter\s+(?:the\s+)?rain\b", re.IGNORECASE)
_RAIN = re.compile(r"\brain(?:y|ing|fall|s)?\b", re.IGNORECASE)


def condition_from_description(description: str) -> tuple:
    """``(condition, flags)`` for a scene description; see the module docstring for the rule.

    Returns:
        condition: ``"day"``, ``"rain"`` or ``"night"``.
        flags: ``{"night": bool, "rain": bool, "after_rain": bool}`` (``rain`` excludes mentions
            that are only "after rain").
    """
    text = description or ""
    night = _NIGHT.search(text) is not None
    after_rain = _AFTER_RAIN.search(text) is not None
    rain = _RAIN.search(_AFTER_RAIN.sub(" ", text)) is not None
    condition = "night" if night else ("rain" if rain else "day")
    return condition, {"night": night, "rain": rain, "after_rain": after_rain}
