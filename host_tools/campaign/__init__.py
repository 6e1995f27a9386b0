"""Campaigns (``ssp-campaign``): the paper's Tables 3-5 and Figure 1 reproduced side by side, and
the studies past them (oscillator requirement, sensitivities).

``engine`` runs chunks of work serially, on a process pool or on a Dask cluster, with a per-chunk
cache so interrupted runs resume; ``cases`` is the work inside a chunk (emulate, solve, measure);
``definitions`` names the campaigns and turns their records into tables and plots; ``cli`` is the
command.
"""
