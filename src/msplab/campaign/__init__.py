"""Robustness campaigns: many closed-loop runs across what the rig may really be, on Dask.

:mod:`~msplab.campaign.variables` (what can vary), :mod:`~msplab.campaign.spec` (the
campaign file and flags), :mod:`~msplab.campaign.cases` (the cases and their seeds),
:mod:`~msplab.campaign.execute` (Dask), :mod:`~msplab.campaign.results` (Parquet) and
:mod:`~msplab.campaign.report` (percentiles, worst cases, sensitivities, figures).
"""
