"""Trajectory-based information analysis of an estimator bank (what the data can tell), in one
namespace: the names of the modules that own it.

* :mod:`.trajectory` -- the nominal trajectory: the model's closed-loop truth model
  (``spec.truth``) driven by a sinusoidal position command (:class:`ehafdd.command.Command`),
  noise-free, mapped into the estimator's scaled state; and the estimator's own discrete model
  driven open loop by its input (the points at which the time-varying linearisation is taken);
* :mod:`.discrete` -- the scaled discrete model's CasADi functions, built once per spec, and the
  constants vector they take;
* :mod:`.gramians` -- the discrete Jacobians along a trajectory and the sensitivities of the
  measured outputs to the initial augmented state, ``Phi(k, k0) = F[k-1] ... F[k0]``, collected
  per measurement into observability Gramians (unweighted) and Fisher information matrices
  (weighted by the sensors' noise);
* :mod:`.crlb` -- the Cramer-Rao lower bound on the relative standard deviation of every
  augmented parameter;
* :mod:`.ekf` -- the bank's filter tuning as arrays and a fault-free EKF run of every estimator
  on noisy synthetic measurements (the same CasADi step functions the C bank is generated from),
  for the spread the filter actually achieves;
* :mod:`.structural` -- the structural map from physical parameters to the model's coefficients
  (A21, A32, ...), which physical parameters can be recovered from them alone and which only in
  combination.

The bank's filter tuning is the one the spec declares (:attr:`ModelSpec.tuning`) or arrays the
runtime's configuration parser produced (modelgen never imports :mod:`runtime` and parses no
configuration file).  Every array is time first.
"""

from __future__ import annotations

from ehafdd.command import PAPER_COMMAND, Command

from .crlb import crlb_std, noise_levels, parameter_rel_std
from .discrete import constant_vector
from .ekf import EKF_CHUNK, FilterTuning, ekf_filter, ekf_run, ekf_spread, filter_tuning
from .gramians import (ChunkGramians, chunk_gramians, estimator_gramian, linearisation,
                       singular_summary, window_gramians)
from .structural import model_coefficients, physical_parameters
from .trajectory import Trajectory, model_trajectory, truth_ratio, truth_spec, truth_trajectory

__all__ = [
    "Command", "PAPER_COMMAND",
    "Trajectory", "truth_spec", "truth_trajectory", "truth_ratio", "model_trajectory",
    "constant_vector",
    "linearisation", "ChunkGramians", "chunk_gramians", "window_gramians", "estimator_gramian",
    "singular_summary",
    "noise_levels", "crlb_std", "parameter_rel_std",
    "FilterTuning", "filter_tuning", "ekf_run", "EKF_CHUNK", "ekf_filter", "ekf_spread",
    "model_coefficients", "physical_parameters",
]
