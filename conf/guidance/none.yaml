# @package _global_
# Vanilla sampling, no guidance.
guidance: null
