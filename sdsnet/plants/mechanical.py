"""Mechanical (second-order) plants written in phase space: the position block and the free block."""

from __future__ import annotations

from sdsnet.plants.base import ControlAffinePlant


class MechanicalPlant(ControlAffinePlant):
    """A second-order plant ``M(q) q̈ + h(q, q̇) = τ`` written as a control-affine plant in phase space.

    Contract for subclasses (beyond ``ControlAffinePlant``'s):

    * the state is ``x = (positions, velocities)``: ``state_names`` lists the ``k`` positions first,
      then their ``k`` velocities in the same order (``n = 2k``, checked when the class is defined);
      the position block of the drift is the velocity block (``ẋ[:k] = x[k:]``) and the position
      rows of ``A`` are identically zero, so ``m < n`` and the plant is not strongly controllable in
      the sense of SPEC §0.1: a speed field must be *consistent* (its position block equal to q̇);
    * ``free_index``: the state rows that the input moves, i.e. the velocity rows ``(k, …, 2k − 1)``
      (the default). The sign-properness analysis (``sdsnet.analysis.sp``) works on this block,
      where ``D = M_true⁻¹ M̂``, and the inverse dynamics uses only these rows of a given ``ẋ``:
      ``p(x, ẋ) = M(q) ẋ[free_index] + h(q, q̇)``;

    Code that needs the phase-space structure tests ``isinstance(plant, MechanicalPlant)``.
    """

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        if len(cls.state_names) % 2:
            raise TypeError(
                f"{cls.__name__}: a MechanicalPlant's state is (positions, velocities); "
                f"state_names={cls.state_names} has an odd length"
            )

    @property
    def free_index(self) -> tuple[int, ...]:
        """The state rows the input moves: the velocity block ``(k, …, n − 1)``, ``k = n // 2``."""
        return tuple(range(self.n // 2, self.n))
