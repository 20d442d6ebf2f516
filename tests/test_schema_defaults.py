"""The study file's physical defaults are the model's (cddopt/model.py, cddopt/trajectories.py).

The defaults are compared field by field against the library's own defaults, so a value
changed in one place and not the other fails here.
"""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from cddopt.model import LENGTH_RANGE_M, BeamParameters, FrameCarriage
from cddopt.study.schema import (
    BeamSection,
    FrameSection,
    GridSection,
    PulsesReference,
    StepReference,
)
from cddopt.trajectories import pulse_train, step_reference


@pytest.mark.parametrize(("section", "dataclass"), [(BeamSection, BeamParameters),
                                                     (FrameSection, FrameCarriage)])
def test_plant_sections_default_to_the_model(section, dataclass):
    model = dataclass()
    names = [f.name for f in dataclasses.fields(dataclass)]
    # the schema section has exactly the dataclass's fields, each with its default
    assert sorted(section.model_fields) == sorted(names)
    study = section()
    for name in names:
        assert getattr(study, name) == getattr(model, name), name
        assert type(getattr(study, name)) is type(getattr(model, name)), name


@pytest.mark.parametrize(("section", "function"), [(StepReference, step_reference),
                                                   (PulsesReference, pulse_train)])
def test_reference_sections_default_to_the_trajectory_functions(section, function):
    params = inspect.signature(function).parameters
    fields = {n: f for n, f in section.model_fields.items() if n != "kind"}
    assert sorted(fields) == sorted(params)
    for name, field in fields.items():
        assert field.default == params[name].default, name


def test_grid_range_defaults_to_the_working_length_range():
    grid = GridSection()
    assert (grid.min_length, grid.max_length) == LENGTH_RANGE_M
    # the longest grid length is the whole beam by default
    assert grid.max_length == BeamParameters().total_length
