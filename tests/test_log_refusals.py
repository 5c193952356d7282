"""Logs read right or refused in one line naming the problem (issue 21 items 10, 11, 12 and 14): strict numbers,
encodings, separators, field sizes, blank lines, FIFOs, the fit degree, and fits that are linear in the rows."""

import os
import threading

import numpy as np
import pytest

from conftest import ROOT
from framework.errors import LogError
from framework.identification import logs
from framework.identification.sensors import fit_operator

LOG = ROOT / "studies" / "examples" / "logs" / "trial_1.csv"
JOINTS = [f"joint{k}" for k in range(1, 7)]


def lines():
    return LOG.read_text().splitlines()


def write(tmp_path, text, name="trial.csv", mode="w"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def refused(path, *fragments, **kwargs):
    with pytest.raises(LogError) as info:
        logs.read_log(path, JOINTS, **kwargs)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)), message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_numbers_with_underscores_or_python_spellings_are_not_numbers(tmp_path):
    rows = lines()
    for bad in ("1_0", "\u0661\u0660", " 0x10", "1e5_0"):
        cells = rows[3].split(",")
        cells[1] = bad
        path = write(tmp_path, "\n".join([*rows[:3], ",".join(cells), *rows[4:]]) + "\n")
        refused(path, "row 4", "column 'q_joint1'", f"not a number: {bad!r}")
    cells = rows[3].split(",")
    cells[1] = " 1.5E-3 "  # a plain number, spaces around it: read
    path = write(tmp_path, "\n".join([*rows[:3], ",".join(cells), *rows[4:]]) + "\n")
    assert logs.read_log(path, JOINTS).record.signals["q"][2, 0] == 1.5e-3


def test_blank_lines_do_not_shift_the_row_numbers(tmp_path):
    rows = lines()
    cells = rows[5].split(",")
    cells[2] = "oops"
    text = "\n".join([rows[0], "", rows[1], "   ", rows[2], rows[3], rows[4], ",".join(cells), *rows[6:]]) + "\n"
    refused(write(tmp_path, text), "row 8,", "not a number: 'oops'")  # line 8 of the file
    t = rows[3].split(",")
    t[0] = rows[2].split(",")[0]  # a duplicated time on line 5 of the file (blank lines above it)
    text = "\n".join([rows[0], "", rows[1], rows[2], "", rows[3].replace(rows[3].split(",")[0], t[0], 1), *rows[4:]])
    refused(write(tmp_path, text + "\n"), "row 6,", "duplicated time")


def test_a_byte_order_mark_is_read_a_foreign_encoding_refused(tmp_path):
    text = LOG.read_text()
    with_bom = logs.read_log(write(tmp_path, "\ufeff" + text, "bom.csv"), JOINTS)
    plain = logs.read_log(LOG, JOINTS)
    assert np.array_equal(with_bom.record.t, plain.record.t)
    latin = text.replace("t,q_joint1", "t,q_joint1", 1).encode() + "# café\n".encode("latin-1")
    refused(write(tmp_path, latin, "latin.csv"), "not UTF-8", "byte 0xe9")


@pytest.mark.parametrize("separator, name", [(";", "';'"), ("\t", "tab")])
def test_other_separators_are_named(tmp_path, separator, name):
    text = "\n".join(line.replace(",", separator) for line in lines()) + "\n"
    refused(write(tmp_path, text), "row 1", f"separated by {name}", "commas")


def test_a_field_over_the_csv_limit_is_refused_naming_its_row(tmp_path):
    rows = lines()
    text = "\n".join([*rows[:4], "1" * 200_000 + rows[4][1:], *rows[5:]]) + "\n"
    refused(write(tmp_path, text), "row 5", "field")


def test_a_fifo_named_like_a_log_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "trial.csv"
    os.mkfifo(fifo)
    outcome = {}
    worker = threading.Thread(target=lambda: outcome.update(message=refused(fifo, "not a regular file")))
    worker.start()
    worker.join(timeout=10)
    if worker.is_alive():  # unblock it before failing
        with open(fifo, "w"):
            pass
        pytest.fail("read_log blocked on a FIFO")
    assert "not a regular file" in outcome["message"]


def test_a_fit_too_low_for_the_derivatives_it_gives_is_refused(tmp_path):
    with pytest.raises(LogError, match=r"joint accelerations .* at degree 0 does not vary: .* at least 2"):
        logs.read_log(LOG, JOINTS, degree=0)
    only_q = tmp_path / "q.csv"
    keep = [k for k, c in enumerate(lines()[0].split(",")) if not c.startswith(("qd_", "a_B", "alpha_B"))]
    only_q.write_text("\n".join(",".join(line.split(",")[k] for k in keep) for line in lines()) + "\n")
    with pytest.raises(LogError, match=r"joint accelerations are derived from the second derivative of the fit of q, "
                       r"which at degree 2 does not vary: the degree must be at least 3"):
        logs.read_log(only_q, JOINTS, degree=2)
    assert logs.read_log(only_q, JOINTS, degree=3).derived == ("qd", "qdd", "alpha_B", "a_B")


def test_a_fit_too_high_for_its_samples_is_refused(tmp_path):
    from framework.identification.sensors import fit_values

    t = np.linspace(0, 3, 400)
    with pytest.raises(Exception, match=r"degree-300 fit of 400 samples is ill-conditioned"):
        fit_values(t, 300, np.sin(t)[:, None], t)
    assert fit_values(t, 15, np.sin(t)[:, None], t).shape == (400, 1)


def test_fits_are_applied_without_an_operator_per_pair_of_rows():
    from framework.identification.sensors import fit_values

    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 2, 300))
    y = rng.normal(size=(300, 3))
    for derivative in (0, 1, 2):
        np.testing.assert_allclose(fit_values(t, 7, y, t, derivative), fit_operator(t, 7, t, derivative) @ y,
                                   rtol=1e-10, atol=1e-10 * np.abs(y).max() * 10 ** (2 * derivative))


def test_a_long_log_is_read_within_a_small_memory_budget(tmp_path, monkeypatch):
    """8000 rows: the derivation fits were N x N operators (0.5 GB each, 3.5 GB at 15 000 rows); now a few arrays
    of N rows."""
    import tracemalloc

    rows = lines()
    header, first = rows[0], [float(v) for v in rows[1].split(",")]
    n = 8_000
    t = np.arange(n) * 1e-3
    data = np.tile(np.array(first), (n, 1))
    data[:, 0] = t
    data[:, 1:] += 1e-3 * np.sin(np.outer(t, np.arange(1, data.shape[1])))
    path = tmp_path / "long.csv"
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.10g")
    tracemalloc.start()
    log = logs.read_log(path, JOINTS)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(log.record.t) == n and peak < 100 * 2**20, peak
    levels = logs.derived_levels([log], {"q": 1e-3, "qd": 1e-3, "v_B": 1e-3, "w_B": 1e-3})
    assert set(levels) == set(log.derived) and all(np.isfinite(v) for v in levels.values())


def test_sigmas_whose_weights_overflow_are_refused(tmp_path):
    from framework.studies.records import check_sigmas
    from framework.errors import ConfigError

    with pytest.raises(ConfigError, match=r"sigma\.q.*1e-300.*weight"):
        check_sigmas({"q": 1e-300, "v_B": 1e-3}, "r.toml [noise]")
    check_sigmas({"q": 1e-9, "v_B": 0.0}, "r.toml [noise]")
