"""The disk memo (framework.memo): one computation per key and code, read back as computed; and the before/after
studies' identifications through it, the same numbers as computed afresh."""

import multiprocessing
import time

import numpy as np
import pytest

import framework.memo as memo_module
from framework.memo import memo
from framework.studies import before_after as ba
from test_feedback import before_after_config


@pytest.fixture
def memo_on(tmp_path, monkeypatch):
    """The memo on (the test session turns it off, conftest.py), in a cache folder of the test's own."""
    monkeypatch.setenv("FFSR_MEMO", "1")
    monkeypatch.setenv("FFSR_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "memo"


def counted(calls: list, value):
    def compute():
        calls.append(1)
        return value
    return compute


def test_a_key_is_computed_once_and_read_back_as_computed(memo_on):
    calls = []
    value = {"theta": np.arange(10.0), "names": ["m", "c"]}
    first = memo("test", {"seeds": [1, 2]}, counted(calls, value))
    again = memo("test", {"seeds": [1, 2]}, counted(calls, {"other": 1}))
    other = memo("test", {"seeds": [1, 3]}, counted(calls, "another key"))
    assert len(calls) == 2 and other == "another key"
    assert again["names"] == value["names"] and np.array_equal(again["theta"], value["theta"])
    assert first is value  # the computing call returns its own value


def test_changed_code_an_unreadable_entry_and_the_switch_compute_again(memo_on, monkeypatch):
    calls = []
    memo("test", 1, counted(calls, "a"))
    monkeypatch.setattr(memo_module, "code_fingerprint", lambda: "another version of the code")
    assert memo("test", 1, counted(calls, "b")) == "b" and len(calls) == 2
    for entry in (memo_on / "test").glob("*.pickle"):
        entry.write_bytes(b"not a pickle")
    assert memo("test", 1, counted(calls, "c")) == "c" and len(calls) == 3
    assert memo("test", 1, counted(calls, "d")) == "c" and len(calls) == 3
    monkeypatch.setenv("FFSR_MEMO", "0")
    assert memo("test", 1, counted(calls, "e")) == "e" and len(calls) == 4


def _slow_compute(path: str) -> str:
    with open(path, "a") as f:
        f.write("computed\n")
    time.sleep(0.5)
    return "slow"


def _ask(path: str) -> str:
    return memo("test", "shared", lambda: _slow_compute(path))


def test_two_processes_asking_at_once_compute_the_key_once(memo_on, tmp_path):
    log = tmp_path / "log.txt"
    with multiprocessing.get_context("fork").Pool(2) as pool:
        answers = pool.map(_ask, [str(log), str(log)])
    assert answers == ["slow", "slow"]
    assert log.read_text().count("computed") == 1


def test_identifications_read_from_the_memo_are_those_computed(memo_on, tmp_path, monkeypatch):
    config = before_after_config(tmp_path, 2, sigma_scale=1.0, drop=("ML (EM)", "designed ML (EM)"))
    seeds = [1000, 1001]
    stored = ba.Identifications(config, config["_source"]).draws(seeds)  # computed, stored
    read = ba.Identifications(config, config["_source"]).draws(seeds)
    monkeypatch.setenv("FFSR_MEMO", "0")
    fresh = ba.Identifications(config, config["_source"]).draws(seeds)
    for a, b, c in zip(stored, read, fresh, strict=True):
        assert a.keys() == b.keys() == c.keys() == {"paper LS (MC)", "ML (MC)"}
        for name in a:
            assert np.array_equal(a[name], b[name]) and np.array_equal(a[name], c[name]), name
    monkeypatch.setenv("FFSR_MEMO", "1")
    quieter = before_after_config(tmp_path, 2, sigma_scale=0.5, drop=("ML (EM)", "designed ML (EM)"))
    other = ba.Identifications(quieter, quieter["_source"]).draws(seeds)  # another noise: another key
    assert not np.array_equal(other[0]["paper LS (MC)"], stored[0]["paper LS (MC)"])
    assert len(list((memo_on / "identifications").glob("*.pickle"))) == 2


def test_estimates_are_stored_by_the_experiments_content_and_read_by_another_study_in_any_batch(memo_on, tmp_path,
                                                                                                  monkeypatch):
    """Estimators.run_many stores each block of seeds per estimator under a hash of the experiment's content: a
    second object (another study's: its own experiment of the same trials, a subset of the estimators, the seeds
    in another order) reads them without computing, bit for bit; another batch of the block (a seed more) is
    computed and gives the same bits for the seeds both hold (a draw's estimate does not depend on its batch);
    another noise is another key; with the memo off, the same numbers."""
    from pathlib import Path

    from framework.studies import estimators as es
    from framework.studies import identification as ident
    from helpers import write_estimators

    write_estimators(tmp_path, 1.0)
    config = es.config_of(Path(tmp_path / "estimators.toml"), "test")

    def estimators(names):
        exp = ident.Experiment(ident.experiment_spec(config), label="test")
        return es.Estimators(exp, list(range(len(exp.trials))), names, config["estimators"]["nodes"],
                             config["estimators"]["instants"])

    runs = []
    real = es.Estimators._run_many
    monkeypatch.setattr(es.Estimators, "_run_many", lambda self, methods, seeds, sigma=None:
                        runs.append(list(seeds)) or real(self, methods, seeds, sigma))
    first = estimators(["paper", "ml"]).run_many(["MC"], [1000, 1001])["MC"]
    assert runs == [[1000, 1001]]
    other = estimators(["ml"])
    read = other.run_many(["MC"], [1001, 1000])["MC"]
    assert runs == [[1000, 1001]] and np.array_equal(read["ml"], first["ml"][::-1])
    wider = other.run_many(["MC"], [1000, 1001, 1002])["MC"]  # (the object's own memo holds 1000 and 1001)
    assert runs[-1] == [1002]
    wider = estimators(["ml"]).run_many(["MC"], [1000, 1001, 1002])["MC"]  # another batch of the block: computed
    assert runs[-1] == [1000, 1001, 1002] and np.array_equal(wider["ml"][:2], first["ml"])
    louder = {k: 2 * v for k, v in config["sensors"]["sigma"].items()}
    estimators(["ml"]).run_many(["MC"], [1000, 1001], louder)
    assert runs[-1] == [1000, 1001]
    monkeypatch.setenv("FFSR_MEMO", "0")
    fresh = estimators(["paper", "ml"]).run_many(["MC"], [1000, 1001])["MC"]
    assert runs[-1] == [1000, 1001] and all(np.array_equal(fresh[n], first[n]) for n in ("paper", "ml"))
