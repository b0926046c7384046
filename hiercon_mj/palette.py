"""One colour map for every view of a run: report figures, the meshcat scene, the video, the MuJoCo arena.

Neutral module (no imports from the rest of the package), so both :mod:`hiercon_mj.sim` and
:mod:`hiercon_mj.viz` read the same table.

Labels: the thesis's atomic propositions have fixed colours whatever else the workspace holds —
``b`` (base) blue, ``g`` (goal) green, ``d`` (danger) red. Any other label takes the next colour of
:data:`EXTRA_LABEL_COLOURS` in the sorted order of the workspace's *other* labels (so adding a label never
recolours b, g or d). Unlabelled cells are light grey.

Robots: by their index in the run's robot order, from :data:`ROBOT_COLOURS`, chosen to be told apart
from every label colour (no blue, green or red) so that a robot is visible on any cell.

Colours are ``"#rrggbb"`` strings; :func:`rgba` and :func:`hex_int` convert them for MuJoCo (floats in
[0, 1]) and meshcat (``0xRRGGBB``).
"""

from __future__ import annotations

from collections.abc import Iterable

#: Fixed label colours (the thesis's propositions).
LABEL_COLOURS: dict[str, str] = {"b": "#4c78a8", "g": "#54a24b", "d": "#e45756"}
#: What the fixed labels mean (legends).
LABEL_NAMES: dict[str, str] = {"b": "base", "g": "goal", "d": "danger"}
#: Colours of any other label, in the sorted order of those labels (cycled).
EXTRA_LABEL_COLOURS: tuple[str, ...] = ("#eeca3b", "#b279a2", "#72b7b2", "#9d755d", "#ff9da6", "#bab0ac")
#: Unlabelled cells.
UNLABELLED_COLOUR = "#dcdcd6"
#: Robot colours by index in the run's robot order (cycled); none is close to a label colour. The first
#: three (a team of three) differ in hue *and* lightness: orange, purple, near-black (purple and magenta,
#: once robots 2 and 3, looked alike on a figure).
ROBOT_COLOURS: tuple[str, ...] = ("#d95f02", "#7b3294", "#222222", "#e7298a", "#8c510a", "#01665e", "#666666")
#: Colours of any other set of series in one figure (simulation faces, sweep groups): the robot colours,
#: so no series is blue, green or red, which mean base, goal and danger everywhere.
SERIES_COLOURS: tuple[str, ...] = ROBOT_COLOURS
#: Markers and line styles that go with :data:`SERIES_COLOURS` (curves that coincide stay visible).
SERIES_MARKERS: tuple[str, ...] = ("o", "s", "^", "D", "v", "P", "X")
SERIES_LINESTYLES: tuple[str, ...] = ("-", "--", ":", "-.")
#: Text and marks of a verdict (holds / violated): neutral; the words say which, never green or red.
VERDICT_COLOUR = "#333333"


def _check_hex(colour: str) -> str:
    if not (isinstance(colour, str) and len(colour) == 7 and colour[0] == "#"):
        raise ValueError(f"colour must be a '#rrggbb' string, got {colour!r}")
    try:
        int(colour[1:], 16)
    except ValueError:
        raise ValueError(f"colour must be a '#rrggbb' string, got {colour!r}") from None
    return colour


def label_colours(labels: Iterable[str]) -> dict[str | None, str]:
    """``label → "#rrggbb"`` for every label in ``labels`` and ``None`` (unlabelled)."""
    labels = set(labels)
    out: dict[str | None, str] = {None: UNLABELLED_COLOUR}
    extra = sorted(lab for lab in labels if lab not in LABEL_COLOURS)
    for lab in labels & LABEL_COLOURS.keys():
        out[lab] = LABEL_COLOURS[lab]
    for k, lab in enumerate(extra):
        out[lab] = EXTRA_LABEL_COLOURS[k % len(EXTRA_LABEL_COLOURS)]
    return out


def label_colour(label: str | None, labels: Iterable[str] = ()) -> str:
    """Colour of one ``label`` (``None``: unlabelled) among the workspace's ``labels``."""
    return label_colours(set(labels) | ({label} if label is not None else set()))[label]


def label_text(label: str) -> str:
    """Legend text of a label: ``"g (goal)"`` for the thesis's propositions, else the label itself."""
    return f"{label} ({LABEL_NAMES[label]})" if label in LABEL_NAMES else label


def robot_colour(index: int) -> str:
    """Colour of the robot at ``index`` (>= 0) in the run's robot order.

    Raises:
        ValueError: a negative or non-integer index.
    """
    if not (isinstance(index, int) and index >= 0):
        raise ValueError(f"robot index must be an integer >= 0, got {index!r}")
    return ROBOT_COLOURS[index % len(ROBOT_COLOURS)]


def series_style(index: int) -> dict[str, str]:
    """Matplotlib ``color``, ``marker`` and ``ls`` of series ``index`` (>= 0) among a figure's series.

    Raises:
        ValueError: a negative or non-integer index.
    """
    if not (isinstance(index, int) and index >= 0):
        raise ValueError(f"series index must be an integer >= 0, got {index!r}")
    return {"color": SERIES_COLOURS[index % len(SERIES_COLOURS)],
            "marker": SERIES_MARKERS[index % len(SERIES_MARKERS)],
            "ls": SERIES_LINESTYLES[index % len(SERIES_LINESTYLES)]}


def rgba(colour: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """``(r, g, b, a)`` floats in [0, 1] of a ``"#rrggbb"`` colour (MuJoCo's ``rgba``)."""
    c = _check_hex(colour)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"`alpha` must be in [0, 1], got {alpha!r}")
    return (int(c[1:3], 16) / 255.0, int(c[3:5], 16) / 255.0, int(c[5:7], 16) / 255.0, float(alpha))


def rgb8(colour: str) -> tuple[int, int, int]:
    """``(r, g, b)`` bytes of a ``"#rrggbb"`` colour (image drawing)."""
    c = _check_hex(colour)
    return int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16)


def hex_int(colour: str) -> int:
    """``0xRRGGBB`` of a ``"#rrggbb"`` colour (meshcat's materials)."""
    return int(_check_hex(colour)[1:], 16)
