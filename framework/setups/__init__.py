"""The library objects the study kinds build from their specs, below the study layer: the control studies'
setup (:mod:`framework.setups.control`). They take specs (frozen dataclasses of a checked config,
:func:`framework.config.spec_of`), never config dicts."""
