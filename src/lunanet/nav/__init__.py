"""Navigation: the crater EKF (:mod:`lunanet.nav.ekf`), its bound (:mod:`lunanet.nav.bounds`),
the catalog landmark error model (:mod:`lunanet.nav.noise`) and the frame-by-frame
:class:`~lunanet.nav.navigator.Navigator`.

Light by design: numpy and scipy only, so it runs on a flight computer and in fast tests. The
navigator (which also imports the matcher) is loaded lazily on first use.
"""

from typing import Any

from lunanet.nav.bounds import PCRBResult, crater_pcrb, pcrb_step, recursive_pcrb
from lunanet.nav.ekf import (
    CraterEKF,
    CraterInnovation,
    CraterObservation,
    EKFConfig,
    UpdateReport,
    chi2_2dof_quantile,
    feature_prior_covariance,
    measurement_model,
    propagation_matrices,
)
from lunanet.nav.noise import MEASURED_REAL_CATALOG_ERROR, CatalogErrorModel, SourceError

__all__ = [
    "MEASURED_REAL_CATALOG_ERROR",
    "CatalogErrorModel",
    "CraterEKF",
    "CraterInnovation",
    "CraterObservation",
    "EKFConfig",
    "NavEstimate",
    "Navigator",
    "NavigatorConfig",
    "PCRBResult",
    "SourceError",
    "UpdateReport",
    "chi2_2dof_quantile",
    "crater_pcrb",
    "feature_prior_covariance",
    "measurement_model",
    "pcrb_step",
    "propagation_matrices",
    "recursive_pcrb",
]


def __getattr__(name: str) -> Any:
    if name in ("NavEstimate", "Navigator", "NavigatorConfig"):
        from lunanet.nav import navigator

        return getattr(navigator, name)
    raise AttributeError(f"module 'lunanet.nav' has no attribute {name!r}")
