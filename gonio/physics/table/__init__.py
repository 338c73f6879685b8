"""Binned isotropic BRDF tables (MERL-compatible) and their file formats."""

from gonio.physics.table.core import BIN_EPS, MERL_SHAPE, BRDFTable, above_horizon, bin_angles, bin_index, fill_nearest
from gonio.physics.table.formats import (
    FORMATS,
    MERL_SCALE,
    read_csv,
    read_merl,
    read_npz,
    read_table,
    write_csv,
    write_merl,
    write_npz,
    write_table,
)

__all__ = [
    "BIN_EPS",
    "BRDFTable",
    "FORMATS",
    "MERL_SCALE",
    "MERL_SHAPE",
    "above_horizon",
    "bin_angles",
    "bin_index",
    "fill_nearest",
    "read_csv",
    "read_merl",
    "read_npz",
    "read_table",
    "write_csv",
    "write_merl",
    "write_npz",
    "write_table",
]
