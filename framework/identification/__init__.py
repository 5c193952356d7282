"""Identification of an unknown body's inertial parameters from motion alone (MC and EM methods)."""

from .estimate import PLANAR_PARAMETERS, PLANAR_ROWS, Estimate, solve
from .regressors import MEASUREMENTS, PARAMETERS, Regressors, phi_of
from .sensors import TABLE3_NOISE, Camera, Record, add_noise, exact_record, fit_operator, fit_record, interior_samples
from .trials import Trial, run_trial

__all__ = ["PARAMETERS", "MEASUREMENTS", "PLANAR_PARAMETERS", "PLANAR_ROWS", "Estimate", "solve", "Regressors",
           "phi_of", "TABLE3_NOISE", "Camera", "Record", "add_noise", "exact_record", "fit_operator", "fit_record",
           "interior_samples", "Trial", "run_trial"]
