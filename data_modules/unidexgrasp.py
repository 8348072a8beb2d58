"""The UniDexGrasp DataModule, importable as `data_modules.unidexgrasp.UniDexGraspDataModule` (defined in `data_modules.dga_datasets`)."""

from .dga_datasets import UniDexGraspDataModule

__all__ = ["UniDexGraspDataModule"]
