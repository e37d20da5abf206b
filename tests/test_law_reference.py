"""Every control law keeps its recorded results on the scenario benchmark, on any CPU.

tests/fixtures/make_law_reference.py recorded every law's outputs step by step (twist, error,
diagnostics) and at the end of a full run (final twist, camera pose, iterations, failure). They are
recomputed here and compared to a tolerance that is derived, case by case, from the run itself:

- Every run is repeated from a start moved by δ = 1e-12 (m or rad, or joint rad) in four fixed
  directions. δ is three orders above the rounding that another CPU's SIMD and BLAS paths put into a step
  (≤ 1e-15 relative: 7e-15 m/s at most on the committed recordings with AVX-512, AVX2 and SSE paths
  forced) and far below anything a law means.
- Where the probes stay within 1e-12 of the run, the outcome is decided by the law, not by rounding:
  there the reference must hold to 1e-9 (absolute and relative), so a change of the law is caught.
- Where the probes move (a run that is unstable along its path, a switch decided within 1e-12 of its
  threshold, an interaction matrix whose condition number makes rounding choose the twist along its
  near-null space), the last bits of any machine decide the result: there the tolerance is 100 times
  the probes' spread. Integers and labels (iterations, failure) must then lie among the probes' values.

Rounding differences are injected at every step, not only at the start; a step's spread from the
probes bounds them as long as the injected error stays below δ / 100 per step over the 40 ticks, which
it does by the figures above.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from vservo.servo.se3 import exp_se3

FIXTURES = Path(__file__).resolve().parent / "fixtures"
_spec = importlib.util.spec_from_file_location("make_law_reference", FIXTURES / "make_law_reference.py")
ref = importlib.util.module_from_spec(_spec)
sys.modules["make_law_reference"] = ref  # dataclasses look their module up
_spec.loader.exec_module(ref)  # type: ignore[union-attr]

pytestmark = pytest.mark.numerics

REFERENCE = np.load(ref.OUT)
CASES = list(ref.cases())
END_OF_RUN = ("V_final", "X_TC_final", "iterations", "failure")
DELTA = 1e-12  # the probes' start offset (m, rad)
TOL = 1e-9  # where the probes do not move: the law's own result, to this (absolute and relative)
SPREAD_FACTOR = 100.0  # where they do: this many times their spread
_rng = np.random.default_rng(20261224)
PROBE_DIRECTIONS = [d / np.linalg.norm(d) for d in _rng.standard_normal((2, 6))]

# the scenarios and laws the reference was recorded for (scenarios and laws added since have no "before")
RECORDED = {tuple(k.split("|")[1:3]) for k in REFERENCE.files}


def _moved(sc, direction: np.ndarray, sign: float):
    """The scenario started δ away: the camera pose by exp(±δ ξ), or the joints by ±δ along ξ."""
    if sc.robot is not None:
        robot = dataclasses.replace(sc.robot, q0=sc.robot.q0 + sign * DELTA * direction)
        return dataclasses.replace(sc, robot=robot)
    return dataclasses.replace(sc, X_TC_initial=sc.X_TC_initial @ exp_se3(sign * DELTA * direction))


def _record(case, path: Path, law_name: str, moved=None) -> dict[str, np.ndarray]:
    scenario = ref.scenario(path, case.distorted)
    return ref.record_outputs(case, scenario if moved is None else moved(scenario), law_name)


def _spread(nominal: np.ndarray, probes: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """Per element, the largest distance of a probe from the run, over the steps every probe has
    (for per-step outputs); and that number of steps."""
    if nominal.ndim == 0 or nominal.dtype.kind in "USi":
        return np.zeros(nominal.shape), len(nominal) if nominal.ndim else 0
    n = min(len(p) for p in [nominal, *probes]) if nominal.ndim else 0
    spread = np.zeros_like(nominal[:n], dtype=float)
    for p in probes:
        with np.errstate(invalid="ignore"):
            d = np.abs(np.asarray(p[:n], dtype=float) - nominal[:n])
        spread = np.fmax(spread, np.where(np.isnan(d), np.inf, d))
    return spread, n


def _check_end(prefix: str, key: str, want: np.ndarray, got: np.ndarray, probes: list[np.ndarray]) -> None:
    values = [got, *probes]
    if want.dtype.kind in "US":
        assert any(str(v) == str(want) for v in values), f"{prefix}{key}: {want} not among {values}"
    elif want.dtype.kind == "i":
        lo, hi = min(int(v) for v in values), max(int(v) for v in values)
        assert lo <= int(want) <= hi, f"{prefix}{key}: {int(want)} outside the probes' [{lo}, {hi}]"
    else:
        spread = np.max([np.abs(np.asarray(p, float) - got) for p in probes], axis=0)
        _assert_close(prefix + key, np.asarray(got, float), want, np.full(want.shape, np.max(spread)))


def _assert_close(what: str, have: np.ndarray, want: np.ndarray, spread: np.ndarray) -> None:
    """|have − want| ≤ TOL (1 + |want|) + SPREAD_FACTOR · spread elementwise; equal infinities and NaN
    where both are NaN pass."""
    limit = TOL * (1.0 + np.abs(want)) + SPREAD_FACTOR * spread
    with np.errstate(invalid="ignore"):
        bad = ~((np.abs(have - want) <= limit) | (have == want) | (np.isnan(have) & np.isnan(want)))
    if np.any(bad):
        i = tuple(int(j) for j in np.argwhere(bad)[0])
        raise AssertionError(f"{what}: {int(bad.sum())} of {bad.size} values differ; first at {i}: "
                             f"{have[i]!r} != {want[i]!r} (allowed {limit[i]:.3g}, probes' spread "
                             f"{spread[i]:.3g})")


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
@pytest.mark.parametrize("law_name", sorted({law for _, law in RECORDED}))
def test_law_matches_reference(case, law_name: str) -> None:
    paths = [p for p in ref.builtin_scenarios() if (p.stem, law_name) in RECORDED
             and (case.name != "full" or p.stem == "corke-rotation-0.3rad")]
    assert paths
    for path in paths:
        prefix = f"{case.name}|{path.stem}|{law_name}|"
        expected = {k[len(prefix):]: REFERENCE[k] for k in REFERENCE.files if k.startswith(prefix)}
        got = _record(case, path, law_name)
        assert sorted(got) == sorted(expected), f"{prefix}: recorded outputs differ"
        probes = [_record(case, path, law_name, lambda sc, d=d, s=s: _moved(sc, d, s))
                  for d in PROBE_DIRECTIONS for s in (1.0, -1.0)]
        # Since the planner work a run ends as soon as a point leaves the image (visibility-lost: such a
        # point cannot be measured); the reference ran on. The law's outputs are compared step by step up
        # to that tick, the end of the run only for runs that still end as before.
        cut = bool(got["failure"] == "visibility-lost") and not bool(expected["failure"] == "visibility-lost")
        for key, want in expected.items():
            have = got[key]
            if key in END_OF_RUN:
                if not cut:
                    _check_end(prefix, key, want, have, [p[key] for p in probes])
                continue
            spread, n = _spread(np.asarray(have, dtype=float), [p[key] for p in probes])
            if cut:
                assert len(have) <= len(want), f"{prefix}{key}: more steps than the reference"
            else:
                _check_end(prefix, "steps", np.array(len(want)), np.array(len(have)),
                           [np.array(len(p[key])) for p in probes])
            m = min(n, len(want))
            # steps past the probes' common length are where the runs already ended differently
            _assert_close(prefix + key, np.asarray(have[:m], float), want[:m], spread[:m])


def test_the_tolerance_is_tight_where_the_probes_agree() -> None:
    """On a well-posed case the probes' spread is far below 1e-9, so the comparison pins the law to
    about 1e-9: a change of the gain by one part in a million is far outside it."""
    case = next(c for c in CASES if c.name == "clean")
    path = next(p for p in ref.builtin_scenarios() if p.stem == "corke-rotation-0.3rad")
    got = _record(case, path, "ibvs")
    probes = [_record(case, path, "ibvs", lambda sc, d=d: _moved(sc, d, 1.0)) for d in PROBE_DIRECTIONS]
    spread, n = _spread(got["V_C"], [p["V_C"] for p in probes])
    assert n == len(got["V_C"]) and SPREAD_FACTOR * np.max(spread) < 0.2 * TOL
    changed = ref.record_outputs(case, ref.scenario(path, False), "ibvs", gain=0.5 * (1 + 1e-6))
    assert np.max(np.abs(changed["V_C"] - got["V_C"])) > 10 * (TOL + SPREAD_FACTOR * np.max(spread))
