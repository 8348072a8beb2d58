# DDPM ancestral sampling, respaced to nfe of the model's num_steps (DGA: 100).
kind: ddpm
method: ancestral
nfe: 100
