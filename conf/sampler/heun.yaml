# Heun's second-order ODE steps (2 network evaluations per step).
kind: flow
method: heun
nfe: 50
