"""The risk protocol's definition (evaluation/protocol.py) and its command-line preset."""
import math

import numpy as np
import pytest

from amd_cosim.cli.main import main
from amd_cosim.evaluation.protocol import (COMPARISON, PROTOCOLS, STRIPE_DERIVATION, STRIPES,
                                           TRAINED_ON, role_records, rsn,
                                           uncontrolled_peak_ductility)


def test_record_roles_are_disjoint_where_they_must_be():
    training, evaluation = role_records("training"), role_records("evaluation")
    assert (len(training), len(evaluation), len(role_records("in-sample"))) == (50, 54, 44)
    assert not set(training) & set(evaluation)
    trained = {rsn(r) for ids in TRAINED_ON.values() for r in ids}
    assert not {rsn(r) for r in evaluation} & trained      # RSN753 both components out
    assert not set(COMPARISON) & (set(training) | set(evaluation))
    assert set(role_records("in-sample")) <= set(training)


def test_every_shipped_controller_is_judged_and_says_what_it_was_trained_on():
    from amd_cosim.controllers import CONTROLLERS
    assert PROTOCOLS["risk"].controllers.split(",") == list(CONTROLLERS)
    assert {key.split()[0] for key in TRAINED_ON} == set(CONTROLLERS)


def test_stripes_cover_the_elastic_range_to_twice_ductility_eight():
    levels = np.array(sorted(STRIPE_DERIVATION))
    med = np.array([STRIPE_DERIVATION[v] for v in levels])
    assert np.all(np.diff(med) > 0)
    mu8 = math.exp(np.interp(math.log(8), np.log(med), np.log(levels)))
    assert STRIPES == tuple(sorted(STRIPES))
    assert STRIPES[-1] >= 2 * mu8                         # a 30 % rise at ductility 8 is inside
    assert STRIPE_DERIVATION[STRIPES[0]] < 1.0            # the lowest stripe is elastic
    assert PROTOCOLS["risk"].stripes == STRIPES


def test_the_derivation_holds_on_a_subset_of_the_training_records():
    """Six training records again, through the function the derivation used: the medians
    at the lowest stripe and near ductility 8 fall where the stored ones say (+-30 %: six of
    the fifty records)."""
    ids = role_records("training")[::9][:6]
    duct = np.array([uncontrolled_peak_ductility(r, (0.1, 1.25), free_vibration_s=1.0) for r in ids])
    med = np.median(duct, axis=0)
    assert med[0] == pytest.approx(STRIPE_DERIVATION[0.1], rel=0.3)
    assert med[1] == pytest.approx(STRIPE_DERIVATION[1.25], rel=0.3)


@pytest.mark.parametrize("extra, message", [
    (["--duration", "5"], "--duration 5.0: fixed by --protocol risk"),
    (["--scale", "pga"], "--scale pga: fixed by --protocol risk"),
    (["--suite", "p695-ff"], "takes its records from --role"),
    (["--records", "p695-nf-pulse:RSN753:a"], "not among the evaluation records"),
    (["--role", "training", "--records", "p695-nf-pulse:RSN181:a"], "not among the training records"),
])
def test_protocol_refusals_before_any_work(tmp_path, capsys, extra, message):
    code = main(["benchmark", "--protocol", "risk", "--out", str(tmp_path / "b"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


def test_role_without_protocol_is_refused(tmp_path, capsys):
    assert main(["benchmark", "--role", "training", "--suite", "p695-ff",
                 "--out", str(tmp_path / "b")]) == 2
    assert "--role training: takes a --protocol" in capsys.readouterr().err
