"""The paper's theory as tools: perturbation factor, symmetrised perturbation, sign-properness."""

from sdsnet.analysis.sp import inverse_jacobian, perturbation_factor, sp_eigenvalues, sp_lambda_min

__all__ = ["inverse_jacobian", "perturbation_factor", "sp_eigenvalues", "sp_lambda_min"]
