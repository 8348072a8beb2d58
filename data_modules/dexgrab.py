"""The DexGRAB DataModule, importable as `data_modules.dexgrab.DexGRABDataModule` (defined in `data_modules.dga_datasets`)."""

from .dga_datasets import DexGRABDataModule

__all__ = ["DexGRABDataModule"]
