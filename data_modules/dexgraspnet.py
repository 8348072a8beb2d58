"""The DexGraspNet DataModule, importable as `data_modules.dexgraspnet.DexGraspNetDataModule` (defined in `data_modules.dga_datasets`)."""

from .dga_datasets import DexGraspNetDataModule

__all__ = ["DexGraspNetDataModule"]
