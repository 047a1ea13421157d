# @package _global_
# Variant (issue 9's robustness of the learnt result): the nominal bioreactor's β 25 % higher (0.025);
# the network learns on this plant and is evaluated on it with γ × 1.13 (perturbation=task).
plant:
  params:
    beta: 0.025
