"""Point-cloud encoder and U-Net velocity / noise networks."""
