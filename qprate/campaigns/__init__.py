"""Monte Carlo campaigns of closed-loop beam cell runs on Dask (``docs/campaigns.md``).

A campaign sweeps a beam cell task script over resolver modes, seeds, start perturbations,
calibration errors, gains and contact stiffnesses, runs every combination on a
``dask.distributed`` cluster (local or any running scheduler), keeps one row per run in a
Parquet dataset and writes a report with plots:

* :mod:`.spec` -- the campaign spec (TOML) and its runs (:func:`load_spec`, :class:`RunParams`);
* :mod:`.run` -- the run function of a worker (:func:`run_beam`, :func:`execute`);
* :mod:`.contact` -- the beam cell with its sockets on springs (``contact_stiffness``);
* :mod:`.oscillation` -- the oscillation test of a force signal;
* :mod:`.driver` -- the Dask driver (:func:`run_campaign`, :class:`CampaignResult`);
* :mod:`.store` -- the results dataset (:class:`ResultStore`); :mod:`.columns` its columns;
  :mod:`.meta` the campaign record ``campaign.json``;
* :mod:`.report`, :mod:`.plots`, :mod:`.stats` -- ``REPORT.md``, its figures, Wilson intervals;
* :mod:`.cli` -- ``qprate campaign``.

The names below load on first use: importing this package imports neither Dask, pyarrow,
matplotlib nor MuJoCo.
"""

from __future__ import annotations

from .._lazy import lazy_attributes

_LAZY = {
    "CampaignResult": ".driver",
    "run_campaign": ".driver",
    "CampaignSpec": ".spec",
    "GainAxis": ".spec",
    "RunParams": ".spec",
    "load_spec": ".spec",
    "parse_spec": ".spec",
    "ResultStore": ".store",
    "write_report": ".report",
    "execute": ".run",
    "run_beam": ".run",
    "detect_oscillation": ".oscillation",
    "wilson_interval": ".stats",
    "compliant_scene": ".contact",
}

__all__ = sorted(_LAZY)

__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY, __all__)
