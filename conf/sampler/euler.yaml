# ODE sampling with Euler steps (paper: 100 steps; EFF-Grasp stays usable at 10).
kind: flow
method: euler
nfe: 100
