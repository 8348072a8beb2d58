# @package _global_
# Generalisation to unseen shape families (issue 13 item 7): the synthetic_small recipe
# trained without the mug, torus and L-shape families (the non-convex ones), from
# scratch; test it on them with
#   effgrasp-sample data=synthetic 'data.families=[mug,torus,l_shape]' split=test ckpt_path=...
# (or effgrasp-study generalisation --heldout-ckpt ...).
defaults:
  - synthetic_small
task_name: synthetic_small_heldout
tags: [synthetic, small, heldout]
data:
  exclude_families: [mug, torus, l_shape]
