"""The viewer's side of the Rerun telemetry: the decision codes and their colours, the state lanes'
values, the series names and the default layout (`blueprint()`). The entities are documented in
`seod.adapters.telemetry`, which writes them.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from seod.scheduler import Decision

# Stable codes: never renumber one; a new decision gets the next free code (and a test fails until it has one).
DECISION_CODES: dict[str, int] = {
    Decision.IDLE.value: 0,
    Decision.COMPUTE.value: 1,
    Decision.GATE.value: 2,
    Decision.SENSOR_GATE.value: 3,
    Decision.OFFLOAD_START.value: 4,
    Decision.ACCEPT_OFFLOAD.value: 5,
    Decision.FALLBACK.value: 6,
}
DECISION_COLORS: dict[str, tuple[int, int, int]] = {
    "idle": (175, 175, 175),
    "compute": (66, 133, 244),
    "gate": (52, 168, 83),
    "sensor_gate": (0, 110, 60),
    "offload_start": (251, 140, 0),
    "accept_offload": (253, 216, 53),
    "fallback": (219, 50, 54),
}


def decision_legend() -> rr.TextDocument:
    """The decision codes as a table, for the viewer's legend panel."""
    rows = "\n".join(f"| {code} | {name} |" for name, code in DECISION_CODES.items())
    return rr.TextDocument(
        "Decisions: coloured lanes per model (top right) and markers in the scene; their codes in the "
        "`decision/<model>` series:\n\n| code | decision |\n|---|---|\n"
        + rows,
        media_type=rr.MediaType.MARKDOWN,
    )


def decision_annotations() -> rr.AnnotationContext:
    """The legend of the decision codes: label and colour per code."""
    return rr.AnnotationContext(
        [
            rr.ClassDescription(info=rr.AnnotationInfo(id=code, label=name, color=DECISION_COLORS[name]))
            for name, code in DECISION_CODES.items()
        ]
    )


# The two-state flags, as state lanes beside the models' decisions: (entity, value 0 state, value 1 state).
FLAG_STATES = {
    "seo/stale": ("fresh", "stale"),
    "safety/intervention": ("passed", "intervened"),
}
FLAG_COLORS = {"fresh": (70, 70, 70), "stale": (219, 50, 54), "passed": (70, 70, 70), "intervened": (171, 71, 188)}
AHEAD_M, BEHIND_M = 35.0, 35.0  # the scene's frame around the ego


# Every panel shows the run from its first tick to the time cursor (following the run when it is live).
_TICKS = rrb.TimeAxis(
    view_range=rrb.TimeRange(
        start=rrb.TimeRangeBoundary.absolute(seq=0), end=rrb.TimeRangeBoundary.cursor_relative()
    ),
)


def _plot(
    name: str,
    contents: str | list[str],
    legend: rrb.Corner2D | None = None,
    y_range: tuple[float, float] | None = None,
) -> rrb.TimeSeriesView:
    """A time series panel; its legend in `legend`'s corner (chosen where the data leave room) or none
    (one series, or the series named in the title)."""
    shown = rrb.PlotLegend(corner=legend) if legend is not None else rrb.PlotLegend(visible=False)
    axis_y = rrb.ScalarAxis(range=y_range) if y_range is not None else None
    return rrb.TimeSeriesView(name=name, contents=contents, plot_legend=shown, axis_x=_TICKS, axis_y=axis_y)


def blueprint(models: Sequence[str] = ()) -> rrb.Blueprint:
    """The default layout: the scene (following the ego), the camera and the event log on the left;
    on the right the decisions as labelled states per model, then one panel per unit.
    `models` is unused (the panels select by entity path; every model of the run shows up)."""
    del models
    corner, tr, br = rrb.Corner2D.LeftTop, rrb.Corner2D.RightTop, rrb.Corner2D.RightBottom
    scene = rrb.Spatial2DView(
        name="scene (top view, m, following the ego; x along the road)",
        origin="/scene",
        background=(40, 40, 40),
        visual_bounds=rrb.VisualBounds2D(x_range=[-BEHIND_M, AHEAD_M], y_range=[-11.0, 7.0]),
    )
    left = rrb.Vertical(
        scene,
        rrb.Spatial2DView(name="camera", origin="/camera"),
        rrb.Horizontal(
            rrb.TextLogView(name="events", origin="/events"),
            rrb.TextDocumentView(name="legend", origin="/legend"),
            column_shares=[3, 2],
        ),
        row_shares=[2, 3, 2],
    )
    states = rrb.StateTimelineView(
        name="decisions per model, critical state, Ψ",
        contents=["+ /decision/**", *(f"+ /{path}" for path in FLAG_STATES)],
    )
    plots = rrb.Grid(
        _plot("δmax (steps) and window tick n (saw), ticks", ["+ /seo/delta_max_ticks", "+ /seo/window_tick"]),
        _plot("Δmax at each window start (s)", "/seo/delta_max_s/**"),
        _plot("energy per model (J, cumulative)", ["+ /energy/**", "- /energy/gain", "- /energy/total/**"], corner),
        _plot("energy gain so far (1 − SEO/baseline)", "/energy/gain/**"),
        _plot("timing (ms; 0–25 shown, the warm-up and overruns above)", "/timing/**", tr, (0.0, 25.0)),
        _plot("barrier h, one line per radar object (1/m)", "/safety/h/**"),
        _plot("steering (rad)", ["+ /control/steering_rad", "+ /control/steering_desired_rad"], br),
        _plot("throttle and brake (0–1)", ["+ /control/throttle", "+ /control/brake"], tr),
        grid_columns=2,
    )
    right = rrb.Vertical(states, plots, row_shares=[1, 3.5])
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[2, 3]),
        rrb.TimePanel(timeline="tick", state="collapsed", play_state="following"),  # opens at the end
        collapse_panels=True,
    )


# Series names in the plot legends (the last path element is ambiguous: `energy/camera/seo`).
def series_name(path: str) -> str:
    parts = path.split("/")
    if parts[0] in ("decision", "energy") and len(parts) >= 2:
        return " ".join(parts[1:])
    if parts[0] == "timing" and len(parts) == 3:
        return f"{parts[1].removesuffix('_ms')} {parts[2]}"
    if parts[0] == "safety" and parts[1] == "h":
        return f"h obstacle {parts[2]}"
    return "/".join(parts[1:]) or path


# Series colours: a model keeps one hue in every panel (its SEO energy and inference full, its baseline
# and offload round trips lighter); the rest fixed, so a title or legend can be read the same way on
# every run. Anything else gets the viewer's own colour.
MODEL_HUES = [(30, 110, 230), (235, 120, 0), (140, 40, 170), (0, 137, 123), (120, 85, 72)]
FIXED_COLORS = {
    "seo/delta_max_ticks": (235, 120, 0),
    "seo/window_tick": (30, 110, 230),
    "timing/tick_ms": (60, 60, 60),
    "timing/lag_ms": (200, 40, 40),
    "control/steering_rad": (30, 110, 230),
    "control/steering_desired_rad": (150, 150, 150),
    "control/throttle": (40, 160, 70),
    "control/brake": (210, 40, 40),
}


def series_color(path: str, models: Sequence[str]) -> tuple[int, int, int] | None:
    """The colour of a series (`models`: the run's models in order of appearance)."""
    if path in FIXED_COLORS:
        return FIXED_COLORS[path]
    parts = path.split("/")
    model, light = None, False
    if parts[0] == "energy" and len(parts) == 3 and parts[1] != "total":
        model, light = parts[1], parts[2] == "baseline"
    elif parts[0] == "timing" and len(parts) == 3:
        model, light = parts[2], parts[1] == "offload_ms"
    if model is None or model not in models:
        return None
    r, g, b = MODEL_HUES[list(models).index(model) % len(MODEL_HUES)]
    return (r + (255 - r) * 11 // 20, g + (255 - g) * 11 // 20, b + (255 - b) * 11 // 20) if light else (r, g, b)
