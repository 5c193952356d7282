"""Reports: the README's config reference, `ffsr compare`, and the ordering and report of `ffsr paper`."""

import json

import numpy as np

import pytest

from conftest import ROOT
from helpers import edit, edits, ffsr_here, study_text

from framework.config import read_toml
from framework.errors import ConfigError, FrameworkError
from framework.report.paper import ReportError, write_report
from framework.runner import paper, run_config, run_study, study_levels
from framework.studies import load_config


def test_study_levels_follow_needs(tmp_path):
    for name, needs in (("a", []), ("b", ["a"]), ("c", ["b", "a"]), ("d", [])):
        (tmp_path / f"{name}.toml").write_text(f'study = "joint_drive"\nneeds = {json.dumps(needs)}\n')
    levels = study_levels(sorted(tmp_path.glob("*.toml")))
    assert [[p.stem for p in level] for level in levels] == [["a", "d"], ["b"], ["c"]]
    (tmp_path / "a.toml").write_text('study = "joint_drive"\nneeds = ["c"]\n')
    with pytest.raises(ConfigError, match="cycle"):
        study_levels(sorted(tmp_path.glob("*.toml")))
    with pytest.raises(ConfigError, match=r"key 'needs': \['zz'\]"):
        (tmp_path / "e.toml").write_text('study = "joint_drive"\nneeds = ["zz"]\n')
        study_levels([tmp_path / "e.toml"])


def test_paper_configs_declare_what_they_read():
    levels = study_levels([ROOT / "studies" / f"{s}.toml" for s in ("table2", "table3", "table4", "fig5", "fig4")])
    first = {p.stem for p in levels[0]}
    assert {"table2", "table3", "table4"} <= first and "fig5" not in first


def test_report_puts_the_paper_beside_ours(tmp_path):
    path = tmp_path / "table2.toml"
    path.write_text(study_text("table2"))
    summary = run_study(path, tmp_path / "table2", quiet=True, figures=False)  # the report reads its summary
    reference = read_toml(ROOT / "studies" / "reference" / "paper.toml")
    clean = {"git_revision": "0123456789abcdef", "git_dirty": False}
    report = write_report(tmp_path, {"table2": summary}, 1.0, {"table3": "it broke"}, reference, clean).read_text()
    assert "## Table 2" in report and "rank MC / EM" in report
    assert "-1.9e+09" in report  # the paper's printed number, beside ours
    assert "Ours are 5, 9, 9, 9, 10, 10" in report
    assert "after joint 5, joint 6" in report.split("**What matches.**")[1].split("**")[0]
    assert "## table3: FAILED" in report and "it broke" in report
    assert "uncommitted" not in report and "`0123456789ab`" in report
    # the verdicts follow the numbers: a paper that printed our solution after joint 2 agrees with us there
    ours = [st for st in summary["sequences"][0]["steps"] if st["method"] == "MC"][1]["minimum_norm_solution"]
    reference["table2"]["rows"][1].update({c: ours[c] for c in reference["table2"]["columns"]})
    report = write_report(tmp_path, {"table2": summary}, 1.0, {}, reference, clean).read_text()
    assert "joint 2" in report.split("**What matches.**")[1].split("**")[0]
    # a summary without a key the report reads is an error, not a sentence in the report
    del summary["sequences"]
    with pytest.raises(ReportError, match="section table2"):
        write_report(tmp_path, {"table2": summary}, 1.0, {}, reference, clean)


def test_compare_two_runs(tmp_path):
    """Two identification studies (Tables 3 and 4 with 3 draws each), run here, side by side."""
    cheap = {"table3": [("draws = 200", "draws = 3"), ("error_budget = true", "error_budget = false")],
             "table4": [("draws = 200", "draws = 3")]}
    for name, changes in cheap.items():
        (tmp_path / f"{name}.toml").write_text(edits(study_text(name), *changes))
        run_config(load_config(tmp_path / f"{name}.toml"), tmp_path / name, quiet=True, figures=False)
    out = tmp_path / "cmp"
    result = ffsr_here("compare", str(tmp_path / "table3"), str(tmp_path / "table4"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "| m: RMS error % (3 draws) / MC |" in result.stdout
    assert (out / "compare.png").exists() and (out / "compare.csv").exists()
    bad = ffsr_here("compare", str(tmp_path / "table3"), str(tmp_path / "nothing"))
    assert bad.returncode == 2 and "no summary.json" in bad.stderr and "Traceback" not in bad.stderr


def test_compare_puts_the_runs_numbers_side_by_side(tmp_path):
    base = edit(study_text("joint_drive"), "t_end = 10.0", "t_end = 2.0")
    for name, amplitude in (("soft", "40.0"), ("hard", "160.0")):
        path = tmp_path / f"{name}.toml"
        path.write_text(edit(base, "amplitude = 120.0", f"amplitude = {amplitude}"))
        run_config(load_config(path), tmp_path / name, quiet=True, figures=False)  # compare reads the summaries
    out = tmp_path / "cmp"
    result = ffsr_here("compare", str(tmp_path / "soft"), str(tmp_path / "hard"), "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = {line.split(",")[0]: line.split(",")[1:] for line in (out / "compare.csv").read_text().splitlines()[1:]}
    for k, name in enumerate(("soft", "hard")):
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert float(rows["final base displacement [m] / x"][k]) == summary["final_base_displacement_m"][0]
    soft, hard = (float(v) for v in rows["final base displacement [m] / x"])
    assert abs(hard) > 2 * abs(soft)  # four times the torque moves the base further
    assert (out / "compare.png").exists()


def test_all_runs_the_levels_in_parallel_and_reports_a_failure(tmp_path):
    """`ffsr all` on a folder of three small studies: b needs a, c fails; two workers run a and c together."""
    studies = tmp_path / "studies"
    (studies / "reference").mkdir(parents=True)
    (studies / "reference" / "paper.toml").write_text((ROOT / "studies" / "reference" / "paper.toml").read_text())
    short = edit(study_text("joint_drive"), "t_end = 10.0", "t_end = 0.5")
    (studies / "a.toml").write_text(short)
    (studies / "b.toml").write_text(edit(short, 'study = "joint_drive"', 'study = "joint_drive"\nneeds = ["a"]'))
    (studies / "c.toml").write_text(edit(short, 'joint = "joint2"', 'joint = "elbow"'))
    assert [[p.stem for p in level] for level in study_levels(sorted(studies.glob("*.toml")))] == [["a", "c"], ["b"]]
    results = tmp_path / "results"
    with pytest.raises(FrameworkError, match=r"studies failed: c: .*no joint named 'elbow'"):
        paper(studies, results, workers=2, everything=True)
    for stem in ("a", "b"):
        assert json.loads((results / stem / "summary.json").read_text())["study"] == stem
    assert not (results / "c").exists()
    report = (results / "README.md").read_text()
    assert "## Other studies" in report and "- [`a`](a/)" in report and "- [`b`](b/)" in report


def _controllers_summary(peak_rac: float, peak_null: float) -> dict:
    def block(kind, rotation, peak):
        return {"model": "true", "type": kind, "control_rate_hz": None, "control_steps": 10,
                "max_position_error_m": peak, "final_position_error_m": peak / 10, "max_orientation_error_rad": 0.0,
                "max_base_rotation_rad": rotation, "peak_torque_Nm": 1.0,
                "compute_time_per_step_s": {"median": 1e-4, "max": 2e-4}}
    return {"title": "t", "controllers": {"rac": block("rac", 0.2, peak_rac),
                                          "reactionless": block("reactionless", 0.01, peak_null)}}


def test_the_controllers_section_states_what_its_numbers_show(tmp_path):
    reference = read_toml(ROOT / "studies" / "reference" / "paper.toml")
    clean = {"git_revision": "0123456789abcdef", "git_dirty": False}
    report = write_report(tmp_path, {"reactionless": _controllers_summary(1e-3, 2e-3)}, 1.0, {}, reference,
                          clean).read_text()
    assert "cuts the base's peak rotation from 0.2 rad to 0.01 rad (20 times)" in report
    assert "the hand at 0.002 m peak error against RAC's 0.001 m" in report
    summary = _controllers_summary(1e-3, 2e-3)
    del summary["controllers"]["rac"]["max_base_rotation_rad"]
    with pytest.raises(ReportError, match="section controllers"):
        write_report(tmp_path, {"reactionless": summary}, 1.0, {}, reference, clean)


def test_fig5_figures_name_every_row_and_draw_before_and_after_together():
    from types import SimpleNamespace

    import matplotlib.pyplot as plt

    from framework.report.fig5 import error_figure, paper_figure

    t = np.linspace(0, 6, 61)

    def run(scale):
        e = scale * np.column_stack([np.sin(t + k) for k in range(6)])
        return SimpleNamespace(t=t, error=e, position_error=np.linalg.norm(e[:, :3], axis=1),
                               orientation_error=np.linalg.norm(e[:, 3:], axis=1))

    runs = {"true": run(1e-12), "nominal": run(0.5), "identified": run(1e-2), "fixed_base": run(0.1)}
    labels = {k: f"{k} model" for k in runs}
    sources = {k: f"model: from {k}" for k in runs}
    fig = error_figure(runs, labels, 4.0, "Fig. 5", sources)
    left, right = fig.axes[0::2], fig.axes[1::2]
    assert all(f"{k} ({k} model)" in ax.get_title() and sources[k] in ax.get_title() for k, ax in zip(runs, left))
    assert "rotation vector" in fig._suptitle.get_text()
    for column in (left, right):  # one unit per column; the round-off row is not blown up to fill its panel
        assert len({ax.get_ylabel() for ax in column}) == 1
        tops = [ax.get_ylim()[1] for ax in column]
        assert min(tops) >= 0.9e-3 * max(tops)  # the floor, 1e-3 of the largest peak (autoscale adds 5 %)
    plt.close(fig)
    fig = paper_figure(runs, labels, 4.0)
    shared = fig.axes[0]
    assert len(shared.lines) >= 6  # the components of both runs on one axis
    assert fig.axes[2].get_yscale() == "log"
    plt.close(fig)
    assert paper_figure({"true": runs["true"]}, labels, 4.0) is None


def test_the_border_check_sees_a_figure_cut_by_its_canvas(tmp_path):
    """The autouse check of conftest (every PNG a test writes) flags a label drawn outside the canvas; the same figure through Output's tight box is whole."""
    import matplotlib.pyplot as plt

    from framework.output import Output

    from helpers import touching_border

    def draw():
        fig, ax = plt.subplots(figsize=(3, 2))
        ax.plot([0, 1], [0, 1])
        ax.set_ylabel("a label pushed off the left edge", labelpad=60)
        return fig

    fig = draw()
    fig.savefig(tmp_path.parent / f"{tmp_path.name}-cut.png")  # outside tmp_path: the autouse check would fail it
    plt.close(fig)
    assert "left" in touching_border(tmp_path.parent / f"{tmp_path.name}-cut.png")
    with Output(tmp_path / "out") as out:
        out.figure(draw, "whole")
    assert touching_border(tmp_path / "out" / "whole.png") == []


def test_log_axes_are_labelled_in_plain_text_as_mathtext_would_label_them():
    """PlainLogFormatter writes the labels matplotlib's own writes (10⁻³ for $10^{-3}$, 2×10⁻³, a sign,
    symlog's 0), with no mathtext left in a drawn log axis's tick labels."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogFormatterSciNotation

    from framework.output import PlainLogFormatter, plain_log_labels

    fig, ax = plt.subplots()
    ax.semilogy([0, 1], [1e-7, 3e2])
    ours = PlainLogFormatter(labelOnlyBase=False)
    ours.set_axis(ax.yaxis)
    theirs = LogFormatterSciNotation(labelOnlyBase=False)
    theirs.set_axis(ax.yaxis)
    expected = {1e-3: "10⁻³", 1.0: "10⁰", 100.0: "10²", 2e-3: "2×10⁻³", 5e4: "5×10⁴", 1e-12: "10⁻¹²",
                -1e-3: "\N{MINUS SIGN}10⁻³", 0.0: "0"}
    for x, label in expected.items():
        assert ours(x) == label, (x, theirs(x))
        assert theirs(x).startswith("$")  # (what it replaces)
    plain_log_labels(fig)
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.yaxis.get_ticklabels(which="both") if t.get_text()]
    assert labels and not any("$" in s for s in labels) and "10⁻⁴" in labels
    assert type(ax.yaxis.get_major_formatter()) is PlainLogFormatter
    plt.close(fig)


def test_fixed_titles_draw_the_pixels_placed_titles_do_and_an_offset_text_gets_matplotlibs_placing(tmp_path):
    """Output.figure places titles at the top of their axes (no measuring of tick labels): the PNG is the one
    matplotlib's placing draws, pixel for pixel; where a y offset text or top tick labels could push a title
    up, the figure is drawn again with matplotlib's placing (and again equals it)."""
    import matplotlib.pyplot as plt
    from PIL import Image

    import framework.output as output
    from framework.output import Output

    def draw(offset: bool, top: bool):
        def make():
            fig, axes = plt.subplots(1, 2, figsize=(7, 3), layout="constrained")
            t = np.linspace(0, 6, 200)
            axes[0].semilogy(t, np.exp(-t) + 1e-6)
            axes[1].plot(t, 1e-7 * np.sin(t) if offset else np.sin(t))
            if top:
                axes[1].xaxis.tick_top()
            for ax in axes:
                ax.set_title("a title long enough to reach the corners of its panel")
            return fig
        return make

    for case in ((False, False), (True, False), (False, True)):
        with Output(tmp_path / f"fixed{case}") as out:
            out.figure(draw(*case), "f")
        (tmp_path / f"placed{case}").mkdir()  # matplotlib's own placing, drawn as Output draws a PNG (no PDF)
        output.save_png(draw(*case)(), tmp_path / f"placed{case}" / "f.png")
        plt.close("all")
        fixed, placed = (np.asarray(Image.open(tmp_path / f"{k}{case}" / "f.png")) for k in ("fixed", "placed"))
        assert fixed.shape == placed.shape and (fixed == placed).all(), case
    fig = draw(True, False)()
    fig.canvas.draw()
    assert output.titles_need_placing(fig)
    plt.close(fig)
    with plt.rc_context(output.FIXED_TITLES):
        fig = draw(False, False)()
    fig.canvas.draw()
    assert not output.titles_need_placing(fig)
    plt.close(fig)
