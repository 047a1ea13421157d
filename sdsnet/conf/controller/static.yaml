# The static inverse-dynamics controller u = p(q, v(q)) (no dynamic feedback).
_target_: sdsnet.control.StaticController
gain: 0.0
clip: false
speed_field:
  _target_: sdsnet.control.ProportionalField
  field_gain: 0.3
