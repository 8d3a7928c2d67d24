"""Non-diffusion baselines from the paper (Table I): regression and an energy-based model."""

from services.models.baselines.ebm import EBMConfig, EnergyModel
from services.models.baselines.regression import RegressionConfig, RegressionModel

__all__ = ["EBMConfig", "EnergyModel", "RegressionConfig", "RegressionModel"]
