"""The excitation study's designed trials are the same experiment as a before/after study's read of them."""

import numpy as np

from conftest import ROOT
from framework.identification.trials import Trial
from framework.studies import before_after as ba
from framework.studies import estimators as es
from framework.studies import excitation
from framework.studies import load_config


def test_the_designed_experiment_is_the_bits_a_reader_of_its_toml_gets(tmp_path):
    """The excitation study builds its designed experiment from the trials as designed_trials.toml gives them (q0
    through its degrees), so its identifications and a before/after study's share one memo fingerprint (and the
    before/after study reads them instead of running them again); from the trials in memory (q0 in radians, as
    designed) the records differ at round-off, and so would the fingerprint."""
    rng = np.random.default_rng(3)
    names = [f"joint{j}" for j in range(1, 7)]
    q0 = tuple(x for x in rng.uniform(-2.0, 2.0, 200) if np.radians(np.degrees(x)) != x)[:6]  # (radians whose
    # degrees do not come back to the same bits)
    trials = [Trial("designed 1", q0, {}, 1.0, {n: tuple(rng.uniform(-0.2, 0.2, 3)) for n in names})]
    (tmp_path / "designed_trials.toml").write_text(excitation._trials_toml(trials))
    config = load_config(ROOT / "studies" / "excitation.toml")
    ours = excitation.designed_experiment(config, trials, "excitation")
    read = ba._designed("designed_trials.toml", "test", tmp_path)
    where = str(ROOT / "studies" / "before_after.toml")
    base = ba.identification_config(load_config(where), where)
    theirs = ba.ident.Experiment(ba.ident.experiment_spec({**base, "trials": read}), label="before_after")
    in_memory = ba.ident.Experiment(ba.ident.experiment_spec(config), trials=trials, label="excitation")

    def fingerprint(exp):
        return es.Estimators(exp, [0], ["ml"], 40, 60).fingerprint()

    assert fingerprint(ours) == fingerprint(theirs)
    assert fingerprint(in_memory) != fingerprint(theirs)
    ids = ba.Identifications(load_config(where), where)
    assert ids.specs["designed"][2] == list(config["identify"]["methods"])  # every data kind, as excitation's
