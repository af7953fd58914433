"""Calibration: grey-box identification of a model's constants from fault-free recordings.

Takes arrays (time, inputs, measurements) and a :class:`~modelgen.spec.ModelSpec`; never the
runtime.  The method (justified in ``docs/calibration.md``):

1. **Grid.**  The recording (e.g. 100 kHz) is block-averaged onto a grid of step ``h`` (default
   100 us): inputs are averaged over the block they act on, measurements over the block they
   observe, and the model output is compared with the matching linear interpolation of the
   simulated output, so the averaging costs no bias and divides the sensor noise by sqrt(h/T).
2. **Model.**  The estimator's continuous-time dynamics with every augmented parameter held at its
   nominal constant (``Ksd = Ksd_nom``, ``beta = beta_nom``), integrated by RK4 on the grid.
   The nominals are held unless ``fit`` names them: then they are the unit's healthy baseline,
   fitted like any constant inside ``AugmentedParameter.healthy`` (a fit outside it is refused,
   so a fault is not absorbed into the baseline).
3. **Equation-error start.**  States that are measured, or are the derivative of a measured state,
   are reconstructed with Savitzky-Golay filters; the constants minimising the error of the state
   equations (a small bounded least-squares problem, scipy) start the output-error fit.
4. **Output error, multiple shooting.**  Node states every ``node_s`` (default 1 ms) are free;
   continuity is a constraint; the weighted sum of squared output errors is minimised by
   multiple-shooting Gauss-Newton (Bock): CasADi gives each interval's exact Jacobians, the node
   increments are condensed onto (initial state, constants), and the bounded linear
   least-squares step is scipy's ``lsq_linear`` (line search, Levenberg-Marquardt fallback).
   Every constant is scaled to O(1) and bounded by its declared range.  (IPOPT on the same NLP
   reaches the same optimum, but building it grows quadratically with the intervals: 150 s for
   a 5 s recording against 16 s here.)
5. **What the data identifies.**  The scaled, noise-weighted output sensitivity of every constant
   (the fitted ones, the held ones and the augmented parameters' nominals) is decomposed by SVD:
   near-null directions are the symmetries (``{beta_nom, Vo}``: only ``beta/Vo`` is seen).  A
   constant asked whose direction the data does not resolve (std > 5 % of its scale with the
   others fitted), or whose Fisher 95 % interval is wider than 20 % of its declared range,
   refuses the recording, naming it: too weakly excited for the constants asked.
6. **Honest uncertainty.**  The residuals at 100 kHz are strongly autocorrelated (model error and
   the closed loop), so the Gauss-Newton covariance is replaced by the sandwich
   ``B^-1 Omega B^-1`` with ``Omega`` the Newey-West (Bartlett) long-run covariance of the score
   contributions, bandwidth by Andrews' AR(1) plug-in rule; intervals are +-1.96 std.
7. **Checks.**  Fit % per channel (``100 (1 - |y - y_hat| / |y - mean y|)``) and the coloured part
   of the residual relative to the sensor noise, on the fit and the validation recordings; a poor
   fit or coloured residuals is a warning (a fault in the recording must not become the nominal).
   A constant outside, at, or with its interval reaching the edge of its declared plausibility
   range is refused (the unit may already be faulty, or a channel is mislabelled), as is any
   breakdown of the numerics (LinAlgError, non-finite values): :class:`CalibrationRefused`,
   one line naming the recording and the fix.

Modules, one step each: :mod:`.data` (the recordings, their checks and grid), :mod:`.model` (the
model as CasADi functions, the fitting ranges), :mod:`.start` (the equation-error start),
:mod:`.shooting` (the output-error fit), :mod:`.covariance` (what the recordings resolve, the
sandwich covariance), :mod:`.symmetries`, :mod:`.checks` (the fit's checks and warnings),
:mod:`.refusals` (the refusal rules and their messages), :mod:`.result`
(:class:`CalibrationResult` and its assembly), :mod:`.procedure` (:func:`calibrate`),
:mod:`.options`.  Names with a leading underscore are shared between these modules only; the
names below are the package's.
"""

from __future__ import annotations

from .data import Data
from .options import Options
from .procedure import calibrate
from .refusals import CalibrationRefused
from .result import CalibrationResult, Result

__all__ = ["CalibrationRefused", "CalibrationResult", "Data", "Options", "Result",
           "calibrate"]
