"""X-tail mixer: pitch (and roll, yaw) commands to four fin deflections, limited per fin.

Fin numbering and sign (the same definition stands in configs/pitch_axis.dbc):
fins 1 upper-right, 2 lower-right, 3 lower-left, 4 upper-left, looking forward
from behind; a fin's positive deflection is a rotation about its own outward
hinge axis by the right-hand rule. Then

    pitch: (+1, +1, -1, -1)   roll: (+1, +1, +1, +1)   yaw: (+1, -1, -1, +1)

The paper's n_e = 2*sqrt(2) (Eq. 7) is four fins times cos 45 deg: a pure pitch
command delta deflects every fin by |delta| and the airframe model already
counts the four of them, so the mixer itself has unit gain.

This project flies the pitch axis only; roll and yaw are kept as inputs so that
the limit is applied to what each fin really gets, and stay zero.
"""

from __future__ import annotations

#: Each fin's share of a pitch command, fins 1..4 (see the module docstring).
PITCH_SIGNS = (1.0, 1.0, -1.0, -1.0)
#: Each fin's share of a roll command.
ROLL_SIGNS = (1.0, 1.0, 1.0, 1.0)
#: Each fin's share of a yaw command.
YAW_SIGNS = (1.0, -1.0, -1.0, 1.0)


def mix(pitch_rad: float, fin_limit_rad: float, roll_rad: float = 0.0,
        yaw_rad: float = 0.0) -> tuple[tuple[float, float, float, float], float]:
    """Fin deflections for the commands, each limited to +-fin_limit_rad.

    Parameters
    ----------
    pitch_rad : float
        Pitch command delta, rad (the control law's limited output).
    fin_limit_rad : float
        Per-fin limit, rad.
    roll_rad : float, optional
        Roll command, rad (zero: this project flies pitch only).
    yaw_rad : float, optional
        Yaw command, rad (zero likewise).

    Returns
    -------
    fins : tuple of float
        Fins 1..4 deflections, rad, each within the limit.
    pitch_rad : float
        The pitch deflection the limited fins really produce (their unmix),
        which is what the internal model must be fed.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 7 (n_e), Eq. 25 and the text after it.
    """
    fins = []
    for p, r, y in zip(PITCH_SIGNS, ROLL_SIGNS, YAW_SIGNS):
        f = p * pitch_rad + r * roll_rad + y * yaw_rad
        fins.append(fin_limit_rad if f > fin_limit_rad else (-fin_limit_rad if f < -fin_limit_rad else f))
    f1, f2, f3, f4 = fins
    return (f1, f2, f3, f4), pitch_from_fins(f1, f2, f3, f4)


def pitch_from_fins(f1: float, f2: float, f3: float, f4: float) -> float:
    """The pitch part of four fin deflections: their projection on `PITCH_SIGNS`.

    Parameters
    ----------
    f1, f2, f3, f4 : float
        Fins 1..4 deflections, rad.

    Returns
    -------
    float
        (f1 + f2 - f3 - f4) / 4, rad.
    """
    return 0.25 * (f1 + f2 - f3 - f4)


#: All four fins at zero deflection: what is commanded outside closed loop.
NEUTRAL_FINS = (0.0, 0.0, 0.0, 0.0)
