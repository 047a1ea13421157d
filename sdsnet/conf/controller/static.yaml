# The static inverse-dynamics controller u = p(q, v(q)) (no dynamic feedback); the speed field comes
# with the plant (conf/task/<plant>.yaml).
_target_: sdsnet.control.StaticController
gain: 0.0
clip: false
