"""Reading a seod Rerun recording (`.rrd`) back: series, entities, the blueprint and annotations.

Used by the tests, the benchmarks and the tools that check a recording's content; the writer is
`seod.adapters.telemetry`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any


def read_scalars(path: Path, entity: str) -> dict[int, float]:
    """Read one scalar series back from a `.rrd` file: tick → value (for tests and tools)."""
    from rerun.chunk import RrdReader

    wanted = "/" + entity.strip("/")
    series: dict[int, float] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path != wanted:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:  # the static series style (name, interpolation)
            continue
        ticks = batch.column("tick").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist()
        for t, v in zip(ticks, values, strict=True):
            series[int(t)] = float(v[0] if isinstance(v, list) else v)
    return series


def entity_paths(path: Path) -> Mapping[str, int]:
    """Entity path → number of rows logged, for a `.rrd` file."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.to_record_batch().num_rows
    return counts


def blueprint_views(path: Path) -> dict[str, tuple[str, str]]:
    """The default blueprint stored in a `.rrd` file: view name → (view class, space origin)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    views: dict[str, tuple[str, str]] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" not in batch.schema.names:
                continue
            names = batch.column("ViewBlueprint:display_name").to_pylist()
            kinds = batch.column("ViewBlueprint:class_identifier").to_pylist()
            origins = batch.column("ViewBlueprint:space_origin").to_pylist()
            for name, kind, origin in zip(names, kinds, origins, strict=True):
                views[name[0]] = (kind[0], origin[0])
    return views


def annotation_labels(path: Path, entity: str = "/") -> dict[int, str]:
    """The class labels of the annotation context logged at `entity` in a `.rrd` file: code → label."""
    from rerun.chunk import RrdReader

    labels: dict[int, str] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path != entity or "AnnotationContext:context" not in batch.schema.names:
            continue
        for row in batch.column("AnnotationContext:context").to_pylist():
            for entry in (e for context in row or [] for e in context):
                labels[int(entry["class_id"])] = entry["class_description"]["info"]["label"]
    return labels


def read_components(path: Path, entity: str, component: str) -> dict[int, Any]:
    """One component of one entity, row by row: tick → value (-1 for static rows)."""
    from rerun.chunk import RrdReader

    wanted = "/" + entity.strip("/")
    rows: dict[int, Any] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path != wanted or component not in batch.schema.names:
            continue
        ticks = batch.column("tick").to_pylist() if "tick" in batch.schema.names else [-1] * batch.num_rows
        for t, v in zip(ticks, batch.column(component).to_pylist(), strict=True):
            rows[int(t)] = v
    return rows
