"""Application services: the workflows the commands call, above the campaign, report and network
packages (docs/architecture.md)."""
