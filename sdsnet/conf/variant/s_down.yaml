# @package _global_
# Variant: the nominal bioreactor's feed substrate S 20 % lower (0.8): v acts 20 % more weakly on c2.
plant:
  params:
    S: 0.8
