"""Bad parameters are refused by the core with a message naming the parameter."""
import math

import pytest

from amdcosim_physics import (Configuration, ParameterError, PlantModel, PlantSimulator,
                              paper_structure)


@pytest.mark.parametrize("field, value, name", [
    ("m", [345.6e3, -1.0, 345.6e3], "m_2"),
    ("Dy", [0.0, 0.017, 0.015], "Dy_1"),
    ("n", 0.5, "n_1"),
    ("k", [9e7, 7e7, math.nan], "k_3"),
    ("alpha", 1.5, "alpha_1"),
    ("A", 0.0, "A_1"),
    ("c", -1.0, "c_1"),
])
def test_structure_parameters(field, value, name):
    with pytest.raises(ParameterError, match=rf"^{name}\b"):
        PlantModel.build(paper_structure().with_values(**{field: value}))


def test_unbounded_hysteresis_is_refused():
    with pytest.raises(ParameterError, match="beta_1 \\+ gamma_1"):
        PlantModel.build(paper_structure().with_values(beta=-0.5, gamma=0.2))


def test_damper_and_configuration_parameters():
    with pytest.raises(ParameterError, match="^mu"):
        PlantModel.build(mu=math.inf)
    with pytest.raises(ParameterError, match="configuration: 'passive'"):
        PlantModel.build(configuration="passive")
    with pytest.raises(ParameterError, match="damper_design"):
        PlantModel.build(damper_design="magic")
    with pytest.raises(ParameterError, match="^k_a"):
        PlantModel.build(damper_design="manual", k_a=-1.0, c_a=0.0)
    with pytest.raises(ParameterError, match="substeps"):
        PlantSimulator(PlantModel.build(), substeps=0)
    with pytest.raises(ParameterError, match="noise_rms"):
        PlantSimulator(PlantModel.build(), noise_rms=math.nan)
    with pytest.raises(ParameterError, match="expected one value or 3"):
        paper_structure().with_values(k=[1.0, 2.0])
    assert Configuration.parse(" AMD ") is Configuration.AMD


def test_non_finite_input_is_refused_at_the_step():
    sim = PlantSimulator(PlantModel.build())
    with pytest.raises(ValueError, match="non-finite input at step 0"):
        sim.step(math.nan, 0.0, 0.001)
