"""Files of the ``reconstruction`` study (written below)."""
