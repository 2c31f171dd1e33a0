"""Ingestion: recordings to dataset v1 sequences (clocks, association, GNSS ground truth, enhancement)."""

from thermalbench.ingest.config import IngestConfig
from thermalbench.ingest.pipeline import IngestResult, ingest

__all__ = ["IngestConfig", "IngestResult", "ingest"]
