"""Ground-truth ZMP from the true state (App. D.1, Eq. A20–A22).

Origin and height convention. Moments are taken about the body-frame origin O, which is the
nominal CoM and lies in the rotor plane (that is why each rotor's thrust has moment arm l
about O, the ΔF terms of A22). The ZMP is the point of the contact (leg) plane, h below O
along −body z, where the horizontal moments of the ground reaction vanish; A22 writes
h = l (§2.2.1: h_com ≈ l), here the two are separate arguments. The paper's ZMP origin, the
geometric centre of the landing base, is the foot of O on that plane, so the returned (x, y)
are its coordinates in both conventions. p_c is the true CoM measured from O.

With F_grf and M_grf the ground reaction and its moment about O, zero horizontal moment about
p = (x, y, −h) gives
    x = (−M_grf,y − h F_grf,x)/F_grf,z,   y = (M_grf,x − h F_grf,y)/F_grf,z,
and M_grf = τ_O − M_thrust with M_thrust = (l(F4 − F2), l(F3 − F1), ·) for the "+" layout of
Eq. A17 (rotor 1 at +x, 2 at −y, 3 at −x, 4 at +y): this is Eq. A22 with ΔF_x = F4 − F2,
ΔF_y = F3 − F1. Aerodynamic drag and rotor yaw torques are, as in the paper, not separated
from the ground reaction.
"""
from __future__ import annotations

from typing import NamedTuple

F_Z_FLOOR = 1e-5   # [N], lower bound on the F_grf,z denominator (App. D.1)


def contact_plane_depth(airframe) -> float:
    """Depth below O of the plane the feet touch [m]: the foot spheres' centres
    (`Airframe.leg_positions`, h_com below O) plus their radius (0.24 + 0.01 m nominal)."""
    return -float(min(z for _, _, z in airframe.leg_positions().tolist())) + airframe.leg_radius


def _floats(x):
    """Python floats (nested for 2-D) from an array or a sequence, cheaply (a list or tuple is
    taken as it is: its numbers enter the same float operations)."""
    if isinstance(x, (list, tuple)):
        return x
    return x.tolist() if hasattr(x, "tolist") else [
        _floats(c) if hasattr(c, "__len__") else float(c) for c in x]


class ZmpTruth(NamedTuple):
    x: float                 # ZMP in the contact plane, body axes [m]
    y: float
    f_grf: tuple             # (3,) true ground reaction force, body frame [N]
    tau_o: tuple             # (3,) total inertial moment about O, Eq. A21 [N m]


def true_zmp(mass: float, inertia, p_c, w_b, w_dot_b, a_prop_o, thrust, arm: float,
             height: float, f_z_floor: float = F_Z_FLOOR) -> ZmpTruth:
    """Eq. A20–A22 from noise-free state.

    mass: true mass [kg]; inertia: (3, 3) true inertia about the true CoM, body axes [kg m²];
    p_c: (3,) true CoM offset from O [m]; w_b, w_dot_b: body rates [rad/s] and their
    derivative [rad/s²]; a_prop_o: (3,) proper acceleration (specific force) of the point O,
    body axes [m/s²] (+g z when resting level); thrust: (4,) signed rotor forces along +z body
    [N]; arm: l, rotor moment arm [m]; height: depth of the contact plane below O [m].
    """
    cx, cy, cz = _floats(p_c)
    wx, wy, wz = _floats(w_b)
    ax_, ay_, az_ = _floats(w_dot_b)
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = _floats(inertia)
    a_ox, a_oy, a_oz = _floats(a_prop_o)
    # Eq. A20: a_c = a_O + ω̇ × p_c + ω × (ω × p_c)
    wpx, wpy, wpz = wy * cz - wz * cy, wz * cx - wx * cz, wx * cy - wy * cx
    acx = a_ox + (ay_ * cz - az_ * cy) + (wy * wpz - wz * wpy)
    acy = a_oy + (az_ * cx - ax_ * cz) + (wz * wpx - wx * wpz)
    acz = a_oz + (ax_ * cy - ay_ * cx) + (wx * wpy - wy * wpx)
    f1, f2, f3, f4 = _floats(thrust)
    # F_grf = m a_c − F_thrust, F_thrust = (0, 0, ΣF_i)
    fx, fy, fz = mass * acx, mass * acy, mass * acz - (f1 + f2 + f3 + f4)
    # Eq. A21: τ_O = I ω̇ + ω × (I ω) + p_c × (m a_c)
    iwx = i00 * wx + i01 * wy + i02 * wz
    iwy = i10 * wx + i11 * wy + i12 * wz
    iwz = i20 * wx + i21 * wy + i22 * wz
    mx, my, mz = mass * acx, mass * acy, mass * acz
    tox = i00 * ax_ + i01 * ay_ + i02 * az_ + (wy * iwz - wz * iwy) + (cy * mz - cz * my)
    toy = i10 * ax_ + i11 * ay_ + i12 * az_ + (wz * iwx - wx * iwz) + (cz * mx - cx * mz)
    toz = i20 * ax_ + i21 * ay_ + i22 * az_ + (wx * iwy - wy * iwx) + (cx * my - cy * mx)
    den = fz if fz > f_z_floor else f_z_floor
    # Eq. A22 (h = height, ΔF_y = F3 − F1, ΔF_x = F4 − F2)
    x = (arm * (f3 - f1) - toy - height * fx) / den
    y = (-arm * (f4 - f2) + tox - height * fy) / den
    return ZmpTruth(x, y, (fx, fy, fz), (tox, toy, toz))
