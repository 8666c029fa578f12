"""seo-replay: the reference drive replays to the reference decisions on any CPU; changes and damage
are reported.

"Any CPU" (issue 20): onnxruntime's float32 kernels round differently per instruction set, so the
continuous fields compare within the tolerance of seod.decisions (its derivation is there and in the
README). Here: the derivation's bound is recomputed from the committed policy on the reference drive,
replays whose network outputs are nudged by a few ulps (another CPU, simulated) still match the
reference, and a changed discrete field is always a difference.
"""

from __future__ import annotations

import json
import math
import random
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from seod_experiments.decisions import CONTINUOUS, CONTROL_TOLERANCE, compare, read_decisions
from seod_tools import replay as replay_cli

from seod import controller as controller_module
from seod.inference import OnnxRunner
from seod.offload.policy import FallbackReason
from seod.scheduler import Decision

DATA = Path(__file__).resolve().parent / "data"
DRIVE = DATA / "drive"
REFERENCE = DATA / "drive.decisions.jsonl"
POLICY = Path(__file__).resolve().parent.parent / "models" / "policy.onnx"


@pytest.fixture(scope="module")
def policy_features(tmp_path_factory: pytest.TempPathFactory) -> Iterator[npt.NDArray[np.float32]]:
    """The reference replay (it must match the reference) and the policy's input on every tick of it."""
    seen: list[npt.NDArray[np.float32]] = []
    act = controller_module.NeuralController.act

    def recording_act(self: controller_module.NeuralController, theta: Any) -> controller_module.Command:
        seen.append(controller_module.features(theta, self.config))
        return act(self, theta)

    out = tmp_path_factory.mktemp("replay") / "d.jsonl"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(controller_module.NeuralController, "act", recording_act)
        assert replay_cli.main([str(DRIVE), "--out", str(out), "--ref", str(REFERENCE)]) == 0
    assert len(seen) > 100
    yield np.stack(seen)


def test_reference_drive_replays_to_the_reference_decisions(policy_features: npt.NDArray[np.float32]) -> None:
    assert policy_features.shape[1] == 32  # the replay itself ran (and matched) in the fixture


def _policy_layers() -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
    import onnx
    from onnx import helper, numpy_helper

    graph = onnx.load(str(POLICY)).graph
    weights = {i.name: numpy_helper.to_array(i).astype(np.float64) for i in graph.initializer}
    layers = []
    for node in graph.node:
        assert node.op_type in ("Gemm", "Relu"), f"the bound below is for a ReLU MLP, not {node.op_type}"
        if node.op_type == "Gemm":
            attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
            assert attrs.get("transA", 0) == 0 and attrs.get("alpha", 1.0) == attrs.get("beta", 1.0) == 1.0
            w = weights[node.input[1]]
            layers.append((w if attrs.get("transB", 0) else w.T, weights[node.input[2]]))
    return layers


def _policy_bound(
    layers: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]],
    f: npt.NDArray[np.float64],
    lam: float = 6.0,
    input_eps: float = 16.0,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The exact (float64) policy output at f and the probabilistic bound of seod.decisions on how far two
    float32 implementations can be from each other: Σ over layers of the output's Jacobian times each dot
    product's rounding (√n·u·‖w∘a‖₂, independent), plus `input_eps`·ε32 on every input feature (the
    features are O(1); ±4-ulp detector outputs move them by ≤ 4.2·ε32 on this drive), λ standard
    deviations, √2 for two machines."""
    u = 2.0**-24
    a, norms, masks = f, [], []
    for k, (w, b) in enumerate(layers):
        z = w @ a + b
        norms.append(np.sqrt((w**2) @ (a**2) + b**2))
        masks.append((z > 0).astype(np.float64) if k < len(layers) - 1 else np.ones_like(z))
        a = z * masks[-1]
    jac = np.eye(len(a))
    variance = np.zeros(len(a))
    for k in range(len(layers) - 1, -1, -1):
        jac = jac * masks[k][None, :]  # d output / d (layer k's pre-activation)
        n = layers[k][0].shape[1] + 1
        variance += (jac**2) @ (n * u * u * norms[k] ** 2)
        jac = jac @ layers[k][0]
    variance += (jac**2) @ np.full(len(f), (input_eps * 2 * u) ** 2)
    return a, lam * np.sqrt(2 * variance)


def test_the_control_tolerance_covers_the_float32_bound_on_the_reference_drive(
    policy_features: npt.NDArray[np.float32],
) -> None:
    import onnxruntime as ort

    layers = _policy_layers()
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(POLICY), options, providers=["CPUExecutionProvider"])
    worst_bound, worst_ratio = 0.0, 0.0
    for f in policy_features:
        exact, bound = _policy_bound(layers, f.astype(np.float64))
        got = session.run(None, {"features": f[None, :]})[0][0].astype(np.float64)
        worst_bound = max(worst_bound, float(bound.max()))
        worst_ratio = max(worst_ratio, float((np.abs(got - exact) / bound).max()))
    # The bound holds for this CPU's kernels against exact arithmetic (with room: another CPU is as far
    # on the other side at most) and the tolerance covers it everywhere on the drive.
    assert worst_ratio < 0.5, worst_ratio
    assert worst_bound <= CONTROL_TOLERANCE.abs, (worst_bound, CONTROL_TOLERANCE.abs)
    assert worst_bound > CONTROL_TOLERANCE.abs / 8  # the tolerance is the bound's, not arbitrarily wide


def test_outputs_nudged_by_a_few_ulps_replay_to_the_reference(tmp_path: Path) -> None:
    """Another CPU, simulated: every float32 output of every network (detectors, policy, the virtual
    edge's) moved by a seeded random 1–4 ulps."""
    rng = np.random.default_rng(20)
    run = OnnxRunner.run

    def nudged(self: OnnxRunner, feeds: Any) -> dict[str, np.ndarray]:
        out = run(self, feeds)
        for name, value in out.items():
            if value.dtype == np.float32:
                steps = rng.integers(1, 5, value.shape) * rng.choice([-1, 1], value.shape)
                bits = value.view(np.int32) + steps.astype(np.int32)  # ±k ulps (same sign: no zero crossing)
                out[name] = np.where(np.isfinite(value) & (value != 0), bits.view(np.float32), value)
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(OnnxRunner, "run", nudged)
        code = replay_cli.main([str(DRIVE), "--out", str(tmp_path / "d.jsonl"), "--ref", str(REFERENCE)])
    _, got = read_decisions(tmp_path / "d.jsonl")
    _, expected = read_decisions(REFERENCE)
    assert code == 0, [str(d) for d in compare(got, expected)][:5]
    steering = [
        abs(a["steering_desired_rad"] - b["steering_desired_rad"]) for a, b in zip(got, expected, strict=True)
    ]
    assert max(steering) > 0  # the nudge reached the outputs


REFERENCE_ROWS = read_decisions(REFERENCE)[1]


def _ulps(x: float, k: int, float32: bool) -> float:
    if float32:
        v = np.array([x], np.float32)
        return float((v.view(np.int32) + np.int32(k)).view(np.float32)[0]) if x != 0 else x
    for _ in range(abs(k)):
        x = math.nextafter(x, math.inf if k > 0 else -math.inf)
    return x


def _perturbed(value: Any, rng: random.Random, float32: bool) -> Any:
    if isinstance(value, dict):
        return {k: _perturbed(v, rng, float32) for k, v in value.items()}
    if isinstance(value, list):
        return [_perturbed(v, rng, float32) for v in value]
    if isinstance(value, float) and math.isfinite(value):
        return _ulps(value, rng.randint(-4, 4), float32)
    return value


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_continuous_fields_a_few_ulps_off_are_identical(seed: int) -> None:
    rng = random.Random(seed)
    float32 = {"steering_desired_rad", "steering_rad", "throttle", "brake"}
    got = [
        {k: _perturbed(v, rng, k in float32) if k in CONTINUOUS else v for k, v in row.items()}
        for row in REFERENCE_ROWS
    ]
    assert [str(d) for d in compare(got, REFERENCE_ROWS)] == []


DECISIONS = [d.value for d in Decision]
OUTCOMES = ["accepted", "rejected", "fallback"]  # TickRecord.offload_outcomes' values
REASONS = [r.value for r in FallbackReason]
MODELS = sorted(REFERENCE_ROWS[0]["decisions"])


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_a_changed_discrete_field_is_always_a_difference(data: st.DataObject) -> None:
    i = data.draw(st.integers(0, len(REFERENCE_ROWS) - 1))
    row = json.loads(json.dumps(REFERENCE_ROWS[i]))
    field = data.draw(
        st.sampled_from(
            [
                "decision",
                "window",
                "window_tick",
                "delta_max_ticks",
                "new_window",
                "stale",
                "intervened",
                "tick",
                "offload_outcomes",
                "fallback_reasons",
            ]
        )
    )
    if field == "decision":
        model = data.draw(st.sampled_from(sorted(row["decisions"])))
        old = row["decisions"][model]
        row["decisions"][model] = data.draw(st.sampled_from([d for d in DECISIONS if d != old]))
        key = f"decisions.{model}"
    elif field in ("offload_outcomes", "fallback_reasons"):  # changed, added where there was none, or gone
        model = data.draw(st.sampled_from(MODELS))
        old = row[field].get(model)
        values = OUTCOMES if field == "offload_outcomes" else REASONS
        new = data.draw(st.sampled_from([v for v in [*values, None] if v != old]))
        if new is None:
            del row[field][model]
        else:
            row[field][model] = new
        key = f"{field}.{model}"
    elif isinstance(row[field], bool):
        row[field] = not row[field]
        key = field
    else:
        row[field] += data.draw(st.integers(-3, 3).filter(bool))
        key = field
    got = [*REFERENCE_ROWS[:i], row, *REFERENCE_ROWS[i + 1 :]]
    differences = list(compare(got, REFERENCE_ROWS))
    assert [d.key for d in differences] == [key]
    assert differences[0].tick == REFERENCE_ROWS[i]["tick"]


def test_a_flag_never_equals_a_number() -> None:
    row = REFERENCE_ROWS[3]
    assert [d.key for d in compare([row | {"stale": 0}], [row])] == ["stale"]
    assert [d.key for d in compare([row | {"delta_max_s": 1e300}], [row | {"delta_max_s": "inf"}])] == [
        "delta_max_s"
    ]


def test_a_changed_decision_is_a_difference(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = REFERENCE.read_text().splitlines()
    for i, line in enumerate(lines[1:], start=1):  # flip the first gated decision of the camera
        row = json.loads(line)
        if row["decisions"].get("camera") == "gate":
            row["decisions"]["camera"] = "compute"
            lines[i] = json.dumps(row)
            tick = row["tick"]
            break
    else:
        pytest.fail("the reference drive has no gated camera sample")
    changed = tmp_path / "changed.jsonl"
    changed.write_text("\n".join(lines) + "\n")
    assert replay_cli.main([str(DRIVE), "--out", str(tmp_path / "d.jsonl"), "--ref", str(changed)]) == 1
    assert f"DIFF tick {tick}: decisions.camera: got 'gate', reference 'compute'" in capsys.readouterr().out


def test_truncated_drive_replays_up_to_the_damage_and_says_where(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    drive = tmp_path / "drive"
    shutil.copytree(DRIVE, drive)
    log = drive / "can.log"
    data = log.read_bytes()
    cut = len(data) // 2 + 7  # mid-line
    log.write_bytes(data[:cut])
    out = tmp_path / "d.jsonl"
    assert replay_cli.main([str(drive), "--out", str(out)]) == 3  # damaged input
    err = capsys.readouterr().err
    assert "damaged recording, replayed up to it" in err and "can.log: damaged at byte" in err
    replayed = len(out.read_text().splitlines()) - 1
    full = len(REFERENCE.read_text().splitlines()) - 1
    assert 0 < replayed < full


def test_the_log_goes_to_the_current_directory_and_never_over_a_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in DRIVE.iterdir())
    assert replay_cli.main([str(DRIVE)]) == 0
    assert (tmp_path / "decisions.jsonl").is_file()
    assert sorted(p.name for p in DRIVE.iterdir()) == before  # nothing written into the recording
    capsys.readouterr()
    assert replay_cli.main([str(DRIVE)]) == 2
    assert "decisions.jsonl exists; pass --force" in capsys.readouterr().err
    assert replay_cli.main([str(DRIVE), "--force"]) == 0


def test_not_a_recording_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert replay_cli.main([str(tmp_path / "absent")]) == 2
    assert replay_cli.main([str(tmp_path), "--out", str(tmp_path / "d.jsonl")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("seo-replay: error: ") for line in err)


@pytest.mark.parametrize("field", ["steering_desired_rad", "steering_rad", "throttle", "brake"])
def test_a_control_output_off_by_more_than_its_tolerance_is_a_difference(field: str) -> None:
    row = REFERENCE_ROWS[10]
    off = row | {field: row[field] + 2 * CONTROL_TOLERANCE.abs}
    assert [d.key for d in compare([off], [row])] == [field]
    within = row | {field: row[field] + CONTROL_TOLERANCE.abs / 2}
    assert list(compare([within], [row])) == []


def test_the_reference_logs_every_offload_outcome() -> None:
    """An accepted offload is logged as such on its accept tick, and the reference drive has some."""
    accepted = [r for r in REFERENCE_ROWS if "accept_offload" in r["decisions"].values()]
    assert accepted
    for row in REFERENCE_ROWS:
        for model, decision in row["decisions"].items():
            is_accepted = row["offload_outcomes"].get(model) == "accepted"
            assert is_accepted == (decision == "accept_offload"), row["tick"]
        assert row["fallback_reasons"] == {}  # the seeded virtual edge answers every request in time


def test_an_edge_that_never_answers_replays_to_logged_fallback_reasons(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The camera's edge stays silent (the query times out): each camera fallback is logged with its
    outcome and reason, and --ref reports them as differences from the reference."""
    from seod_experiments.virtual_edge import VirtualEdge

    edge = VirtualEdge._edge

    def silent_camera(self: VirtualEdge, request: Any) -> Any:
        return [] if request.name == "camera" else edge(self, request)

    out = tmp_path / "d.jsonl"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(VirtualEdge, "_edge", silent_camera)
        assert replay_cli.main([str(DRIVE), "--out", str(out), "--ref", str(REFERENCE)]) == 1
    printed = capsys.readouterr().out
    assert "DIFF tick" in printed
    _, rows = read_decisions(out)
    fallbacks = [r for r in rows if r["decisions"].get("camera") == "fallback"]
    assert fallbacks
    for row in fallbacks:
        assert row["offload_outcomes"]["camera"] == "fallback"
        assert row["fallback_reasons"]["camera"] == FallbackReason.TIMEOUT.value
    assert all("camera" not in r["fallback_reasons"] for r in rows if r not in fallbacks)
    assert "differences" not in printed  # (on stderr)
    keys = {(d.tick, d.key) for d in compare(rows, REFERENCE_ROWS)}
    for row in fallbacks:
        assert {(row["tick"], "fallback_reasons.camera"), (row["tick"], "offload_outcomes.camera")} <= keys
