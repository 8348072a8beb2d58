"""Lightning DataModules, one per grasp dataset, sharing `data_modules.base`."""
