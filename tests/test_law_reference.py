"""Every control law keeps today's results to 1e-9 on the scenario benchmark (issue 12, item 2): the
outputs recorded by tests/fixtures/make_law_reference.py before the fast core are recomputed here, step
by step (twist, error, diagnostics) and at the end of a full run (final twist and camera pose)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"
_spec = importlib.util.spec_from_file_location("make_law_reference", FIXTURES / "make_law_reference.py")
ref = importlib.util.module_from_spec(_spec)
sys.modules["make_law_reference"] = ref  # dataclasses look their module up
_spec.loader.exec_module(ref)  # type: ignore[union-attr]

REFERENCE = np.load(ref.OUT)
CASES = list(ref.cases())
# A case whose interaction matrix reaches a condition number above this is numerically singular
# (κ·ε > 1e-4): the twist's part along the near-null space is decided by rounding, not by the method, so
# one ulp anywhere upstream changes it (ibvs-mean on chaumette-conundrum: the mean of the current and the
# desired features degenerates under a rotation by π). There only the outcome, the iteration count and
# the feature error per step (to SINGULAR_RTOL: the noise twist moves the features a little) are compared.
SINGULAR_CONDITION = 1e12
WELL_POSED = ("error_px", "iterations", "failure")
SINGULAR_RTOL = 1e-6
END_OF_RUN = ("V_final", "X_TC_final", "iterations", "failure")


# the scenarios and laws the reference was recorded for (scenarios and laws added since have no "before")
RECORDED = {tuple(k.split("|")[1:3]) for k in REFERENCE.files}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
@pytest.mark.parametrize("law_name", sorted({law for _, law in RECORDED}))
def test_law_matches_reference(case, law_name: str) -> None:
    paths = [p for p in ref.builtin_scenarios() if (p.stem, law_name) in RECORDED
             and (case.name != "full" or p.stem == "corke-rotation-0.3rad")]
    assert paths
    for path in paths:
        prefix = f"{case.name}|{path.stem}|{law_name}|"
        expected = {k[len(prefix):]: REFERENCE[k] for k in REFERENCE.files if k.startswith(prefix)}
        got = ref.record_case(case, path, law_name)
        assert sorted(got) == sorted(expected), f"{prefix}: recorded outputs differ"
        singular = "diag.condition" in expected and np.max(expected["diag.condition"]) > SINGULAR_CONDITION
        # Since the planner issue a run ends as soon as a point leaves the image (visibility-lost: such a
        # point cannot be measured); the reference ran on. The law's outputs are compared step by step up
        # to that tick, the end of the run only for runs that still end as before.
        cut = bool(got["failure"] == "visibility-lost") and not bool(expected["failure"] == "visibility-lost")
        for key, want in expected.items():
            if singular and key not in WELL_POSED:
                continue
            have = got[key]
            if cut and key in END_OF_RUN:
                continue
            if cut:
                assert len(have) <= len(want), f"{prefix}{key}: more steps than the reference"
                want = want[:len(have)]
            if want.dtype.kind in "US" or want.dtype.kind == "i":
                assert have == want, f"{prefix}{key}: {have} != {want}"
            else:
                rtol = SINGULAR_RTOL if singular else 1e-9
                np.testing.assert_allclose(have, want, rtol=rtol, atol=1e-9, err_msg=prefix + key)
