"""System identification of the axis from recorded runs (ROS-free): the valve map, the moving
mass and the LuGre friction (docs/MODEL.md §2-§4), fitted with ``scipy.optimize.least_squares``
to bags of offline or ROS runs (``pneumatic-cascade identify``).

* :mod:`.data`: :func:`load_ident_data` -> :class:`IdentData` (samples, applied voltage,
  constants of the recorded config)
* :mod:`.fit`: :func:`fit_valve`, :func:`fit_mechanics`, :func:`fit_presliding`, :func:`identify`
  -> :class:`FitResult` / :class:`Identification`; :func:`to_params` (the ``model.*`` keys)
"""

from .data import (
    IdentData,
    IdentError,
    command_delay_samples,
    concatenate,
    ident_data_from_run,
    load_ident_data,
)
from .fit import (
    Estimate,
    FitResult,
    Identification,
    ValveCurve,
    check_motion,
    fit_mechanics,
    fit_presliding,
    fit_valve,
    identify,
    to_params,
)

__all__ = [
    "Estimate",
    "FitResult",
    "IdentData",
    "IdentError",
    "Identification",
    "ValveCurve",
    "check_motion",
    "command_delay_samples",
    "concatenate",
    "fit_mechanics",
    "fit_presliding",
    "fit_valve",
    "ident_data_from_run",
    "identify",
    "load_ident_data",
    "to_params",
]
