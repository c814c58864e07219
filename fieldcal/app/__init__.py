"""Application services: the workflows the commands call, above the campaign, report, network
and simulation packages (docs/architecture.md): the campaign operations (``campaigns``,
``batch``), the demo, the ad-hoc fit, multilateration, simulated runs and the seed paper's
figures (``seedhall``)."""
