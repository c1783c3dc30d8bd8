"""The day / rain / night rule on scene descriptions."""

from __future__ import annotations

import pytest

from vobench.data.conditions import condition_from_description


@pytest.mark.parametrize("description, condition, night, rain, after_rain", [
    ("Parked truck, construction, intersection, turn left, following a van", "day", False, False, False),
    ("Rain, pedestrians, parked cars", "rain", False, True, False),
    ("heavy RAIN at the intersection", "rain", False, True, False),
    ("Raining, wipers on", "rain", False, True, False),
    ("Night, rain, parked cars", "night", True, True, False),       # night wins over rain
    ("Night, after rain, parked cars", "night", True, False, True),  # scene-1094
    ("After rain, wet road, peds", "day", False, False, True),      # wet but not raining
    ("after rain, then rain again", "rain", False, True, True),
    ("Wait at train station, peds", "day", False, False, False),    # no 'rain' inside 'train'
    ("Drain cover, brain-shaped sign, Lorraine st", "day", False, False, False),
    ("knights bridge, nightclub", "day", False, False, False),
    ("Nighttime drive", "night", True, False, False),
    ("", "day", False, False, False),
])
def test_condition_rule(description, condition, night, rain, after_rain):
    cond, flags = condition_from_description(description)
    assert cond == condition
    assert flags == {"night": night, "rain": rain, "after_rain": after_rain}


def test_substring_rule_differs_only_where_intended():
    # The common rule ('rain' in text.lower()) calls these rain; ours does not.
    for text in ("train station", "drain", "Night, after rain"):
        assert "rain" in text.lower()
        assert condition_from_description(text)[0] != "rain"
