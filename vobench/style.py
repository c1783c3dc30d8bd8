"""One order, colour and label per method, for every table and figure of every result set.

Tables and figures sort methods by :data:`METHOD_ORDER` (the paper's Table II order: the
classical baseline, the learned single-camera one, the EKF, MC-Fusion), with the reference rows
(:data:`REFERENCE_METHODS`, which no method can beat by learning) last and methods not listed
after them, alphabetically. A method keeps its colour in every figure, whatever else is plotted
beside it (colours from matplotlib's colour-blind-safe ``tab10`` cycle; the references grey).
No matplotlib import here: the tables use it too.
"""

from __future__ import annotations

__all__ = ["METHOD_ORDER", "REFERENCE_METHODS", "METHOD_STYLE", "SHORT_LABELS", "GROUNDTRUTH_STYLE", "ordered",
           "style_of"]

METHOD_ORDER = ("orb", "deepvo", "ekf", "mcfusion", "zero-motion", "constant-velocity")

#: baselines that bound the scale of the errors; figures can leave them out (``references=False``)
REFERENCE_METHODS = ("zero-motion", "constant-velocity")

#: method -> matplotlib line/box properties and the label figures print
METHOD_STYLE = {
    "orb": {"color": "#1f77b4", "label": "ORB VO"},
    "deepvo": {"color": "#ff7f0e", "label": "DeepVO"},
    "ekf": {"color": "#2ca02c", "label": "EKF"},
    "mcfusion": {"color": "#d62728", "label": "MC-Fusion"},
    "zero-motion": {"color": "#7f7f7f", "label": "zero motion (ref.)", "linestyle": ":"},
    "constant-velocity": {"color": "#bcbd22", "label": "const. velocity (oracle ref.)", "linestyle": "--"},
}

#: method -> the short label of a box plot's tick (a few characters per line)
SHORT_LABELS = {"orb": "ORB VO", "deepvo": "DeepVO", "ekf": "EKF", "mcfusion": "MC-Fusion",
                "zero-motion": "zero motion\n(ref.)", "constant-velocity": "const. vel.\n(oracle)"}

#: ground truth: black, drawn above every estimate
GROUNDTRUTH_STYLE = {"color": "black", "label": "ground truth", "linestyle": "--", "linewidth": 1.6, "zorder": 10}

# colours for methods outside the table (tab10's remaining entries), assigned by name
_SPARE = ("#9467bd", "#8c564b", "#e377c2", "#17becf")


def ordered(methods) -> list:
    """``methods`` in the fixed order (unknown ones after the known, alphabetically)."""
    return sorted(set(methods), key=lambda m: (METHOD_ORDER.index(m) if m in METHOD_ORDER else len(METHOD_ORDER), m))


def style_of(method: str) -> dict:
    """The line style of ``method``: ``color``, ``label`` and optionally ``linestyle``; a method
    outside :data:`METHOD_STYLE` gets a spare colour chosen by its name (stable across runs)."""
    if method in METHOD_STYLE:
        return dict(METHOD_STYLE[method])
    return {"color": _SPARE[sum(map(ord, method)) % len(_SPARE)], "label": method}
