"""Unit conversions, used only at file and display edges; everything inside is SI."""

KMH_PER_MPS = 3.6
J_PER_KWH = 3.6e6
STANDARD_GRAVITY_MPS2 = 9.80665


def kmh_to_mps(speed_kmh: float) -> float:
    return speed_kmh / KMH_PER_MPS


def mps_to_kmh(speed_mps: float) -> float:
    return speed_mps * KMH_PER_MPS


def j_to_kwh(energy_j: float) -> float:
    return energy_j / J_PER_KWH


def kwh_to_j(energy_kwh: float) -> float:
    return energy_kwh * J_PER_KWH


def permil_to_ratio(gradient_permil: float) -> float:
    """Gradient in permil (rise per 1000 m run) to a plain ratio (rise per metre)."""
    return gradient_permil / 1000.0
