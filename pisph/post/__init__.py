"""Post-processing of finished runs (``pisph post RUN``): measurements from the snapshots, as CSV, JSON
and PNG."""
