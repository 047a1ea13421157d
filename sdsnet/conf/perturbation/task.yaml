# @package _global_
# The plant's own evaluation perturbation (task.perturbation of conf/task/<plant>.yaml): γ × 1.13 on
# the bioreactor, the 2 kg grasp/release on the arm, ... — what a learnt model is tested against.
perturbation: ${task.perturbation}
