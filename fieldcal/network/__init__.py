"""network.yaml, imports and results around the core network adjustment (docs/network.md)."""
