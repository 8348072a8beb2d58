"""The RealDex DataModule, importable as `data_modules.realdex.RealDexDataModule` (defined in `data_modules.dga_datasets`)."""

from .dga_datasets import RealDexDataModule

__all__ = ["RealDexDataModule"]
