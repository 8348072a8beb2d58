"""LightningModules: FlowMatchingModule, DiffusionModule."""
