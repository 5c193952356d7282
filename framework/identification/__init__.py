"""Identification of an unknown body's inertial parameters from motion alone (MC and EM methods)."""

from ..inertia import phi_of
from .data import IdentificationData, NoiseModel, TrialData
from .estimate import PLANAR_PARAMETERS, PLANAR_ROWS, Estimate, least_squares, solve
from .regressors import MEASUREMENTS, PARAMETERS, Regressors
from .sensors import (TABLE3_NOISE, Camera, Record, Sampler, Sampling, add_noise, exact_record, fit_operator,
                      fit_record, fit_values, interior_samples)
from .trials import Trial, run_trial

__all__ = ["PARAMETERS", "MEASUREMENTS", "PLANAR_PARAMETERS", "PLANAR_ROWS", "Estimate", "solve", "least_squares",
           "Regressors", "phi_of", "TABLE3_NOISE", "Camera", "Record", "Sampler", "Sampling", "add_noise",
           "exact_record", "fit_operator", "fit_record", "fit_values", "interior_samples", "Trial", "run_trial",
           "IdentificationData", "NoiseModel", "TrialData"]
