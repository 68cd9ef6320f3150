"""Exporters of VPTwin logs into foreign dataset formats (one module per format)."""
