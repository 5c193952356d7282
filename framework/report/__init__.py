"""The report layer: turns study results into figures, tables and prose.

One module per study kind writes that study's figures (PNG, PDF) and tables
(CSV, Markdown) into its result folder (:func:`write`); the modules of
:mod:`framework.report.paper` write the sections of ``results/README.md``.
"""

from __future__ import annotations

from . import base_modes, before_after, controllers, estimators, excitation, fig4, fig5, identification, joint_drive, reconstruction, records

WRITERS = {"joint_drive": joint_drive.write, "fig5": fig5.write, "fig4": fig4.write, "controllers": controllers.write,
           "estimators": estimators.write, "excitation": excitation.write,
           "identification": identification.write, "records": records.write, "before_after": before_after.write,
           "reconstruction": reconstruction.write, "base_modes": base_modes.write}


def write(kind: str, result, out) -> None:
    """Write the figures and tables of a study of ``kind`` into the open :class:`~framework.output.Output`."""
    WRITERS[kind](result, out)
