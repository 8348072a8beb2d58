"""The MultiDex DataModule, importable as `data_modules.multidex.MultiDexDataModule` (defined in `data_modules.dga_datasets`)."""

from .dga_datasets import MultiDexDataModule

__all__ = ["MultiDexDataModule"]
