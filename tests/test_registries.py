"""Every plug-in point has one registry, and every registry is complete: each built-in loads and obeys its
contract, every study kind has its report writer, every identification estimator a study names its label."""

import inspect

import pytest

from controllers.feedback import ESTIMATOR_REGISTRY, SENSOR_REGISTRY
from controllers.registry import CONTROLLERS
from framework import report
from framework.errors import ConfigError
from framework.identification import regression
from framework.identification.logs import LOG_FORMATS
from framework.identification.registry import ESTIMATORS, labels
from framework.registry import Registry
from framework.studies import KINDS, before_after, estimators, records


def test_every_study_kind_has_its_writer_and_obeys_the_contract():
    assert set(KINDS) == set(report.WRITERS)
    for name in KINDS:
        kind = KINDS[name]
        assert isinstance(kind, KINDS.contract), name
        assert callable(report.WRITERS[name]) and len(inspect.signature(report.WRITERS[name]).parameters) == 2, name


@pytest.mark.parametrize("registry, members", [(CONTROLLERS, ("__call__",)), (SENSOR_REGISTRY, ("measure",)),
                                               (ESTIMATOR_REGISTRY, ("reset", "update"))],
                         ids=["controllers", "sensors", "state estimators"])
def test_every_builtin_part_of_the_loop_loads_and_has_its_contracts_calls(registry, members):
    for name, cls in registry.all().items():
        assert inspect.isclass(cls), name
        for member in members:
            assert callable(getattr(cls, member, None)), (name, member)
        assert inspect.getdoc(cls), name


def test_every_identification_estimator_a_study_names_has_one_label():
    names = set(ESTIMATORS)
    assert set(regression.ESTIMATORS) <= names and all(isinstance(f, ESTIMATORS.contract)
                                                        for f in regression.ESTIMATORS.values())
    assert set(estimators.ESTIMATORS) == set(records.ESTIMATORS) == names
    assert set(before_after.SETUP["estimator"].choices) == names
    for name in names:  # one label, the logs' likelihood estimators saying that they estimate the joint motion too
        assert records.ESTIMATORS[name].startswith(estimators.ESTIMATORS[name]) and labels()[name]
    assert all(LOG_FORMATS[name] for name in LOG_FORMATS)


def test_an_unknown_name_lists_the_choices_and_module_class_is_imported(tmp_path):
    registry = Registry("widget", {"a": len, "b": "json:dumps"})
    with pytest.raises(ConfigError, match=r"here: unknown widget type 'c' \(built-in: a, b; or 'module:Class'"):
        registry.get("c", "here")
    assert registry["b"].__name__ == "dumps" and registry.get("a", "here") is len
    (tmp_path / "mine.py").write_text("class Widget:\n    pass\n")
    assert registry.get("mine:Widget", "here", tmp_path).__name__ == "Widget"
    with pytest.raises(ConfigError, match=r"module 'mine' has no class 'Gadget'"):
        registry.get("mine:Gadget", "here", tmp_path)
    (tmp_path / "exits.py").write_text("import sys\nsys.exit(3)\n")
    with pytest.raises(ConfigError, match=r"cannot import module 'exits' of widget type 'exits:W': SystemExit: 3"):
        registry.get("exits:W", "here", tmp_path)
