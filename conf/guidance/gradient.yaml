# DGA-style gradient guidance: normalised energy gradient at the predicted clean sample.
_target_: effgrasp.flow.GradientGuidance
_partial_: true
scale: 1.0
through_model: true
schedule: linear
