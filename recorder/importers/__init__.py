"""Importers of foreign episode formats into VPTwin logs (one module per format)."""

from recorder.importers.aloha_hdf5 import AlohaImport, import_aloha_hdf5, parse_size

__all__ = ["AlohaImport", "import_aloha_hdf5", "parse_size"]
