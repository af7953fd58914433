"""The Python entry point for a recording, and its results as pandas DataFrames.

:func:`diagnose` takes a recording -- a file in any format :mod:`runtime.io.formats` reads, or
a pandas DataFrame with the time as its index or as a column -- and returns a
:class:`Diagnosis`: the ``result.json`` content (``result``) and, as DataFrames indexed by time,
the estimates, the flags and the timeline of candidates.  :func:`run_frame` does the same for
the histories of :meth:`runtime.Bank.run`.

pandas comes with the optional extra ``pip install 'ehafdd[formats]'`` (the runtime's numerics
need numpy, ctypes and a C compiler only); the DataFrame properties say so when it is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import RecordingError


def _pandas():
    try:
        import pandas
    except ImportError:
        raise RecordingError("DataFrame results need the Python package 'pandas', which is not "
                             "installed: pip install 'ehafdd[formats]'") from None
    return pandas


def _estimate_columns(bank) -> list[tuple[str, str]]:
    return [(e, s["name"]) for e in bank.names for s in bank.manifest["states"]]


@dataclass(frozen=True)
class Diagnosis:
    """One recording's diagnosis: the ``result.json`` content and its histories.

    ``result`` is the dict ``ehafdd diagnose`` writes as ``result.json`` (``diagnosis``,
    ``signature``, ``diagnoses``, ``estimates``, ``recording_info``, ...); ``bank`` the bank that
    ran; ``data`` its :class:`~runtime.studies.data.StudyData` (stored samples, time first).
    """

    result: dict
    bank: object
    data: object

    @property
    def diagnosis(self) -> str:
        """The final diagnosis (``none``, a fault name, ``unknown``, ...)."""
        return self.result["diagnosis"]

    @property
    def estimates(self):
        """Estimates in SI as a DataFrame: index ``t_s`` (the stored samples), columns
        ``(estimator, state)``; NaN while an estimator is diverged."""
        pd = _pandas()
        est = self.data.estimates
        cols = pd.MultiIndex.from_tuples(_estimate_columns(self.bank),
                                         names=["estimator", "state"])
        return pd.DataFrame(est.reshape(est.shape[0], -1), index=pd.Index(self.data.t,
                            name="t_s"), columns=cols)

    @property
    def flags(self):
        """The residual flags as a bool DataFrame: index ``t_s``, one column per D-matrix column
        (``FS1``, ``BM2``, ...)."""
        pd = _pandas()
        from .fdi.diagnosis import dmatrix_from_manifest
        cols = dmatrix_from_manifest(self.bank.manifest).columns
        return pd.DataFrame(np.asarray(self.data.evaluation.flags, dtype=bool),
                            index=pd.Index(self.data.evaluation.t, name="t_s"),
                            columns=list(cols))

    @property
    def timeline(self):
        """The candidate diagnosis at each change: columns ``t_s`` and ``candidate``."""
        pd = _pandas()
        return pd.DataFrame(self.result["timeline"], columns=["t_s", "candidate"])

    @property
    def diagnoses(self):
        """The settled diagnoses in order (faults in sequence): one row each, with ``fault``,
        ``start_s``, ``cleared_at_s`` and the other fields of ``result["diagnoses"]``."""
        pd = _pandas()
        return pd.DataFrame(self.result["diagnoses"])


def diagnose(recording, model: str = "eha", *, out: str | Path | None = None, config=None,
             columns: dict | str | Path | None = None, fault_start_s: float | None = None,
             figures: bool = True, bank=None) -> Diagnosis:
    """Diagnose a recording, as ``ehafdd diagnose`` does, and return the results.

    Parameters
    ----------
    recording : str, Path or pandas.DataFrame
        A file (``.csv``, ``.mat``, ``.parquet``, ``.h5``/``.hdf5``, ``.tdms``, ``.mf4``/``.mdf``)
        or a DataFrame whose columns are the channels and whose index (or a column ``t``) is
        the time in s (a timedelta or datetime index counts from its first sample).
    model : str
        The bank (a model name or generated folder); default ``eha``.
    out : str or Path, optional
        Also write ``result.json`` (and, with ``figures``, the PNG) into this folder, atomically.
    config : optional
        Bank configuration (a TOML path or a :class:`~runtime.io.config.BankConfig`).
    columns : dict, str or Path, optional
        A column map (signal -> {column, unit}, or the path of a TOML map), as ``--columns``.
    fault_start_s : float, optional
        When the fault is known to have begun (s): the delays and false alarms are reported
        against it.
    figures : bool
        Draw the figure when writing to ``out``.
    bank : Bank, optional
        A loaded bank to use instead of ``model`` and ``config``.

    Returns
    -------
    Diagnosis

    Raises
    ------
    RecordingError
        The recording cannot be read or validated (one line naming the file and the fix).

    Examples
    --------
    >>> import pandas as pd                                   # doctest: +SKIP
    >>> df = pd.read_parquet("stand.parquet")                 # doctest: +SKIP
    >>> d = diagnose(df.set_index("t"))                       # doctest: +SKIP
    >>> d.diagnosis, d.estimates[("E1", "beta")].iloc[-1]     # doctest: +SKIP
    """
    from .io.columns import load_column_map, parse_column_map
    from .studies.study import diagnose_recording, recording_name
    cmap = (None if columns is None else load_column_map(columns)
            if isinstance(columns, (str, Path)) else parse_column_map(columns, "columns"))
    bank, _, data, res = diagnose_recording(recording, model, config, cmap, fault_start_s, bank)
    if out is not None:
        from .io.atomic import staged_directory, write_json
        out = Path(out)
        with staged_directory(out) as stage:
            if figures:
                from .report.figures import study_figures
                res["figures"] = [str(out / p.name) for p in
                                  study_figures(recording_name(recording), bank, data, stage)]
            write_json(stage / "result.json", res)
    return Diagnosis(res, bank, data)


def run_frame(bank, run, t0: float = 0.0):
    """The estimates of a :meth:`runtime.Bank.run` as a DataFrame.

    Parameters
    ----------
    bank : Bank
        The bank that ran.
    run : BankRun
        Its histories.
    t0 : float
        Time of sample 0, s.

    Returns
    -------
    pandas.DataFrame
        Index ``t_s`` (``t0 + k T`` of the stored samples), columns ``(estimator, state)`` in SI,
        and ``(estimator, "nis")`` the normalised innovation squared.
    """
    pd = _pandas()
    x = run.x
    cols = _estimate_columns(bank) + [(e, "nis") for e in bank.names]
    values = np.concatenate([x.reshape(x.shape[0], -1), run.nis], axis=1)
    return pd.DataFrame(values, index=pd.Index(t0 + run.k * bank.T, name="t_s"),
                        columns=pd.MultiIndex.from_tuples(cols, names=["estimator", "state"]))
