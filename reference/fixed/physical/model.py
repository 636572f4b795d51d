"""The bulk model of the arm computed on line from a state, on either backend.

The same equations as ``reference.dynamics`` (Kane's method over the chain of rigid bodies)
and ``reference.controllers.physical.model`` (the model corrected by theta = [m_p, sigma_j,
dKd_j, b_i]), written once over the backend operations (``reference.fixed.backend``) so that
the firmware can evaluate them in integers. Chain order (base to tip) inside; the paper's
order x = [q; delta] outside. Signal names in quotes are the scaling plan's entries.

- ``geometry``: absolute angles phi_i, sin/cos (Q1.30 in integers), the centre-of-mass
  Jacobians Jc_i (2.1) "phys.com_jacobian", m_i Jc_i "phys.weighted_jacobian", the tip
  Jacobian J = [J_q, J_delta] (2.4) "phys.jacobian" and the end-point p = f(x) (2.3).
- ``rates``: omega_i (sum of the rates up to body i) "phys.omega", omega_i^2 (cos, sin)
  "phys.centripetal", and J_dot x_dot = -sum_l L_l omega_l^2 u_l "phys.jdot_xdot" (2.4).
- ``mass_and_bias``: A = sum_i m_i Jc_i^T Jc_i + I + m_p J_t^T J_t "phys.mass" and
  c = sum_i m_i Jc_i^T a_i + m_p J_t^T (J_t_dot x_dot + g e_y) + [b; 0] "phys.bias", with
  a_i = -(sum_{l<i} L_l omega_l^2 u_l + r_i omega_i^2 u_i) + g e_y "phys.com_acc" (2.1).
- ``cartesian``: (2.5)-(2.6) and E (3.4) through J_q^-1 only ("phys.jq_inverse"):
  Jz^-1 = [[J_q^-1, -J_q^-1 J_delta], [0, I]], so A_c[:, :n] = A[:, :n] J_q^-1
  "phys.cartesian_mass", B_pp = B_qq J_q^-1 "phys.cartesian_damping", c_c = c - A_c[:, :n]
  (J_dot x_dot) ("phys.jdot_force", "phys.cartesian_bias"); E_ep, E_ee are the last m rows
  of A^-1, the transpose of the solution of A X = [0; I_m] ("phys.mass_solve", A symmetric).
- ``nominal_residual`` / ``regressor``: r = [tau; -Ks0 delta - Kd0 delta_dot] - (A0 x_dd + B0
  x_dot + c0) "est.raw_residual" and Phi (columns "est.raw_phi.payload|stiffness|damping|bias")
  of the estimator (r = Phi theta).
"""

from __future__ import annotations

from dataclasses import dataclass

from ...arm import ArmSpec
from ...dynamics import ArmDynamics
from .. import linalg
from ..program import TRIG_FRAC, AdaptiveProgram
from ..words import WordGroup

#: format of the parameters the law applies (theta_applied), a contract with the estimator
THETA_SITE = "est.theta_applied"
RESIDUAL_SITE = "est.raw_residual"
PHI_SITES = ("est.raw_phi.payload", "est.raw_phi.stiffness", "est.raw_phi.damping",
             "est.raw_phi.bias")


@dataclass
class ModelConstants:
    """What the model needs of the nominal arm, in real units, chain order unless said."""

    n: int
    m: int
    chain_order: list[int]           # chain joint i is x[chain_order[i]]
    lengths: list[float]             # L_i, m
    masses: list[float]              # m_i, kg
    com: list[float]                 # r_i, m (proximal joint to centre of mass)
    rotational: list[list[float]]    # sum of inertias and actuator inertias, kg m^2
    actuator_damping: list[float]    # B_qq, x order (n)
    gravity: float                   # m/s^2
    stiffness: list[float]           # Ks0_j, N m/rad (m)
    damping: list[float]             # Kd0_j, N m s/rad (m)

    @property
    def size(self) -> int:
        return self.n + self.m

    @property
    def bodies(self) -> int:
        return len(self.lengths)

    def constant_groups(self) -> dict[str, list[float]]:
        """The model's constant groups (one Q format each) and their values."""
        return {
            "const.phys.length": self.lengths + self.com,
            "const.phys.mass": self.masses,
            "const.phys.rotational": [v for row in self.rotational for v in row],
            "const.phys.damping": self.actuator_damping,
            "const.phys.gravity": [self.gravity],
            "const.phys.stiffness": self.stiffness or [0.0],
            "const.phys.fict_damping": self.damping or [0.0],
        }


def model_constants(arm: ArmSpec) -> ModelConstants:
    dyn = ArmDynamics(arm)
    return ModelConstants(
        n=dyn.n, m=dyn.m, chain_order=[int(v) for v in dyn._chain_of],
        lengths=[float(v) for v in dyn.lengths], masses=[float(v) for v in dyn.masses],
        com=[float(v) for v in dyn.com_distance], rotational=dyn._scalar_rotational,
        actuator_damping=list(arm.actuator_damping), gravity=float(dyn.gravity),
        stiffness=list(arm.fictitious_stiffness), damping=list(arm.fictitious_damping))


@dataclass
class Geometry:
    """The chain at one configuration (chain order inside the lists)."""

    absolute: list          # phi_i (binary angles in integers)
    sin: list
    cos: list
    com_x: list             # Jc_i[x, j] for j <= i, list of lists (row i has i + 1 entries)
    com_y: list
    weighted_x: list        # m_i Jc_i
    weighted_y: list
    jacobian: list          # J, n x (n+m), x order


@dataclass
class Rates:
    """What the model needs of x_dot along the chain."""

    centripetal_x: list     # omega_i^2 cos phi_i
    centripetal_y: list     # omega_i^2 sin phi_i
    jdot_xdot: list         # J_dot x_dot, n (x, y, and 0 for the orientation)


@dataclass
class Cartesian:
    """The blocks of the corrected cartesian model (2.5)-(2.6) and E (3.4) the law uses."""

    a_pp: list
    a_ep: list
    b_pp: list
    c_p: list
    c_e: list
    e_ep: list              # m x n
    e_ee: list              # m x m
    jq_inverse: list        # J_q^-1, n x n


class BulkModel:
    """The model on a backend; constants converted once."""

    def __init__(self, backend, constants: ModelConstants):
        self.b = backend
        self.k = k = constants
        self.n, self.m = k.n, k.m
        # chain index of each x entry
        self.order = [k.chain_order.index(a) for a in range(k.size)]
        c = self._const
        # negated constants are the negated words (the C negates the product: T2_NEG)
        self.c_length = [c("const.phys.length", v) for v in k.lengths]
        self.c_minus_length = [_negated(v) for v in self.c_length]
        self.c_com = [c("const.phys.length", v) for v in k.com]
        self.c_minus_com = [_negated(v) for v in self.c_com]
        self.c_mass = [c("const.phys.mass", v) for v in k.masses]
        self.c_rotational = [[c("const.phys.rotational", v) for v in row] for row in k.rotational]
        self.c_damping = [c("const.phys.damping", v) for v in k.actuator_damping]
        self.c_gravity = c("const.phys.gravity", k.gravity)
        self.c_stiffness = [c("const.phys.stiffness", v) for v in k.stiffness]
        self.c_minus_stiffness = [_negated(v) for v in self.c_stiffness]
        self.c_minus_fict_damping = [_negated(c("const.phys.fict_damping", v))
                                     for v in k.damping]
        self.v_one_jacobian = self._in("phys.jacobian", 1.0)
        self.v_one_phi_bias = self._in(PHI_SITES[3], 1.0)
        self.f_trig = TRIG_FRAC if backend.fixed else None

    # constants as (value, frac) and values in a signal's format, as the paper program does
    _const = AdaptiveProgram._const
    _in = AdaptiveProgram._in

    def firmware_words(self) -> tuple[dict[str, WordGroup], dict[str, int]]:
        """The model's constant groups (L, c, m, the rotational terms, Kd, g, Ks, then the
        fictitious joints' damping, held negated here: the C negates the product) and the words
        it holds in a signal's format, each checked to fit int32."""
        group, pairs = WordGroup.of, WordGroup.of_pairs
        constants = {
            "link_length": pairs(self.c_length, "link_length"),
            "com_distance": pairs(self.c_com, "com_distance"),
            "body_mass": pairs(self.c_mass, "body_mass"),
            "rotational": pairs(self.c_rotational, "rotational"),
            "actuator_damping": pairs(self.c_damping, "actuator_damping"),
            "gravity": group(self.c_gravity, "gravity"),
            "stiffness": pairs(self.c_stiffness, "stiffness"),
            "fict_damping": pairs([_negated(v) for v in self.c_minus_fict_damping],
                                  "fict_damping"),
        }
        held = {"one_jacobian": self.v_one_jacobian, "one_phi_bias": self.v_one_phi_bias}
        return constants, held

    # -- configuration ---------------------------------------------------------------------
    def chain(self, angles) -> tuple[list, list, list]:
        """Absolute angles phi_i and their sines and cosines along the chain, from x =
        ``angles`` (x order; binary angles in integers, radians in float)."""
        b, k = self.b, self.k
        absolute, sin, cos = [], [], []
        for i in range(k.bodies):
            angle = angles[k.chain_order[i]]
            absolute.append(angle if not absolute else b.add_angles(absolute[-1], angle))
            s, c = b.sin_cos(absolute[-1])
            sin.append(s)
            cos.append(c)
        return absolute, sin, cos

    def geometry(self, angles) -> Geometry:
        """The chain at x = ``angles`` with its Jacobians."""
        b, k, ft = self.b, self.k, self.f_trig
        absolute, sin, cos = self.chain(angles)
        com_x, com_y, weighted_x, weighted_y = [], [], [], []
        for i in range(k.bodies):
            row_x, row_y = [], []
            for j in range(i + 1):   # d c_i/d phi_j = sum_{j<=l<i} L_l u_perp_l + r_i u_perp_i
                row_x.append(b.lincomb("phys.com_jacobian",
                                       [(*self.c_minus_length[l], sin[l], ft) for l in range(j, i)]
                                       + [(*self.c_minus_com[i], sin[i], ft)]))
                row_y.append(b.lincomb("phys.com_jacobian",
                                       [(*self.c_length[l], cos[l], ft) for l in range(j, i)]
                                       + [(*self.c_com[i], cos[i], ft)]))
            com_x.append(row_x)
            com_y.append(row_y)
            f_jc = b.frac("phys.com_jacobian")
            weighted_x.append([b.lincomb("phys.weighted_jacobian", [(*self.c_mass[i], v, f_jc)])
                               for v in row_x])
            weighted_y.append([b.lincomb("phys.weighted_jacobian", [(*self.c_mass[i], v, f_jc)])
                               for v in row_y])
        # (2.4): column j (chain) = sum_{l >= j} L_l u_perp_l; the orientation row is ones
        columns_x = [b.lincomb("phys.jacobian", [(*self.c_minus_length[l], sin[l], ft)
                                                 for l in range(j, k.bodies)])
                     for j in range(k.bodies)]
        columns_y = [b.lincomb("phys.jacobian", [(*self.c_length[l], cos[l], ft)
                                                 for l in range(j, k.bodies)])
                     for j in range(k.bodies)]
        jacobian = [[columns_x[self.order[a]] for a in range(k.size)],
                    [columns_y[self.order[a]] for a in range(k.size)]]
        if self.n == 3:
            jacobian.append([self.v_one_jacobian] * k.size)
        return Geometry(absolute, sin, cos, com_x, com_y, weighted_x, weighted_y, jacobian)

    def endpoint(self, absolute, sin, cos) -> list:
        """p = f(x) (2.3) from ``chain``: the tip position, and the last body's angle for
        n = 3."""
        b, ft = self.b, self.f_trig
        p = [b.lincomb("endpoint", [(*self.c_length[i], cos[i], ft)
                                    for i in range(self.k.bodies)]),
             b.lincomb("endpoint", [(*self.c_length[i], sin[i], ft)
                                    for i in range(self.k.bodies)])]
        if self.n == 3:
            p.append(b.binary_to_rad("endpoint", absolute[-1]))
        return p

    # -- rates -----------------------------------------------------------------------------
    def rates(self, geometry: Geometry, x_dot, f_rate) -> Rates:
        """omega_i^2 u_i along the chain and J_dot x_dot (x_dot in format ``f_rate``)."""
        b, k, ft = self.b, self.k, self.f_trig
        cx, cy = [], []
        for i in range(k.bodies):
            omega = b.lincomb("phys.omega", [(x_dot[k.chain_order[l]], f_rate)
                                             for l in range(i + 1)])
            f_w = b.frac("phys.omega")
            omega_sq = b.lincomb("phys.omega_sq", [(omega, f_w, omega, f_w)])
            f_w2 = b.frac("phys.omega_sq")
            cx.append(b.lincomb("phys.centripetal", [(omega_sq, f_w2, geometry.cos[i], ft)]))
            cy.append(b.lincomb("phys.centripetal", [(omega_sq, f_w2, geometry.sin[i], ft)]))
        f_c = b.frac("phys.centripetal")
        jdot = [b.lincomb("phys.jdot_xdot", [(*self.c_minus_length[i], cx[i], f_c)
                                             for i in range(k.bodies)]),
                b.lincomb("phys.jdot_xdot", [(*self.c_minus_length[i], cy[i], f_c)
                                             for i in range(k.bodies)])]
        if self.n == 3:
            jdot.append(0 * jdot[0])
        return Rates(cx, cy, jdot)

    # -- (2.1) -----------------------------------------------------------------------------
    def tip_acceleration(self, geometry: Geometry, rates: Rates, x_dd=None, f_acc=None) -> list:
        """J_t x_dd + J_t_dot x_dot + g e_y (x_dd None: without the first term), "phys.tip_acc"."""
        b = self.b
        f_j, f_jd = b.frac("phys.jacobian"), b.frac("phys.jdot_xdot")
        out = []
        for row in range(2):
            terms = []
            if x_dd is not None:        # the products first: one format per accumulator
                product = b.lincomb("phys.tip_jacobian_acc",
                                    [(geometry.jacobian[row][a], f_j, x_dd[a], f_acc)
                                     for a in range(self.k.size)])
                terms.append((product, b.frac("phys.tip_jacobian_acc")))
            terms.append((rates.jdot_xdot[row], f_jd))
            if row == 1:
                terms.append(self.c_gravity)
            out.append(b.lincomb("phys.tip_acc", terms))
        return out

    def mass_and_bias(self, geometry: Geometry, rates: Rates, payload, bias_torque,
                      f_theta) -> tuple[list, list]:
        """A and c (x order) of the arm with ``payload`` at the tip and ``bias_torque`` on the
        actual joints (words in ``f_theta``; zero words: the nominal model)."""
        b, k, n = self.b, self.k, self.n
        f_jc, f_w = b.frac("phys.com_jacobian"), b.frac("phys.weighted_jacobian")
        f_c, f_j = b.frac("phys.centripetal"), b.frac("phys.jacobian")
        jt = geometry.jacobian
        tip_gram = [[b.lincomb("phys.tip_gram", [(jt[0][a], f_j, jt[0][c], f_j),
                                                 (jt[1][a], f_j, jt[1][c], f_j)])
                     for c in range(k.size)] for a in range(k.size)]
        f_tg = b.frac("phys.tip_gram")
        size = k.size
        mass = [[None] * size for _ in range(size)]
        for a in range(size):
            for c in range(a + 1):
                j, l = self.order[a], self.order[c]
                terms = [self.c_rotational[j][l]]
                for i in range(max(j, l), k.bodies):
                    terms.append((geometry.weighted_x[i][j], f_w, geometry.com_x[i][l], f_jc))
                    terms.append((geometry.weighted_y[i][j], f_w, geometry.com_y[i][l], f_jc))
                terms.append((payload, f_theta, tip_gram[a][c], f_tg))
                mass[a][c] = mass[c][a] = b.lincomb("phys.mass", terms)
        acc_x, acc_y = [], []
        for i in range(k.bodies):
            acc_x.append(b.lincomb("phys.com_acc",
                                   [(*self.c_minus_length[l], rates.centripetal_x[l], f_c)
                                    for l in range(i)]
                                   + [(*self.c_minus_com[i], rates.centripetal_x[i], f_c)]))
            # the centripetal products first, then gravity: a single word aligned with them
            # would overflow the 64-bit accumulator
            centripetal_y = b.lincomb("phys.com_acc",
                                      [(*self.c_minus_length[l], rates.centripetal_y[l], f_c)
                                       for l in range(i)]
                                      + [(*self.c_minus_com[i], rates.centripetal_y[i], f_c)])
            acc_y.append(b.lincomb("phys.com_acc", [(centripetal_y, b.frac("phys.com_acc")),
                                                    self.c_gravity]))
        tip = self.tip_acceleration(geometry, rates)
        f_ta, f_a = b.frac("phys.tip_acc"), b.frac("phys.com_acc")
        bias = []
        for a in range(size):
            j = self.order[a]
            terms = []
            for i in range(j, k.bodies):
                terms.append((geometry.weighted_x[i][j], f_w, acc_x[i], f_a))
                terms.append((geometry.weighted_y[i][j], f_w, acc_y[i], f_a))
            tip_force = b.lincomb("phys.tip_force", [(jt[0][a], f_j, tip[0], f_ta),
                                                     (jt[1][a], f_j, tip[1], f_ta)])
            terms.append((payload, f_theta, tip_force, b.frac("phys.tip_force")))
            if a < n:
                terms.append((bias_torque[a], f_theta))
            bias.append(b.lincomb("phys.bias", terms))
        return mass, bias

    # -- (2.5)-(2.6), (3.4) ----------------------------------------------------------------
    def jq_inverse(self, geometry: Geometry):
        """J_q^-1 ("phys.jq_inverse"), or None when J_q is singular."""
        jq = [row[:self.n] for row in geometry.jacobian]
        inverse, ok = linalg.gauss_jordan_inverse(self.b, "phys.jq_inverse", jq,
                                                  self.b.frac("phys.jacobian"))
        return inverse if ok else None

    def cartesian(self, geometry: Geometry, rates: Rates, mass, bias, jq_inverse=None):
        """The cartesian blocks and E; None when J_q or A is singular (a pivot below
        ``linalg.PIVOT_MIN``). ``jq_inverse``: J_q^-1 when the caller has it."""
        b, n, m, size = self.b, self.n, self.m, self.k.size
        f_m, f_bias = b.frac("phys.mass"), b.frac("phys.bias")
        if jq_inverse is None:
            jq_inverse = self.jq_inverse(geometry)
            if jq_inverse is None:
                return None
        f_ji = b.frac("phys.jq_inverse.right")
        a_cart = [[b.lincomb("phys.cartesian_mass", [(mass[r][l], f_m, jq_inverse[l][c], f_ji)
                                                     for l in range(n)])
                   for c in range(n)] for r in range(size)]
        b_pp = [[b.lincomb("phys.cartesian_damping", [(*self.c_damping[i], jq_inverse[i][c],
                                                        f_ji)])
                 for c in range(n)] for i in range(n)]
        f_ac, f_jd = b.frac("phys.cartesian_mass"), b.frac("phys.jdot_xdot")
        jdot_force = [b.lincomb("phys.jdot_force", [(a_cart[r][l], f_ac, rates.jdot_xdot[l], f_jd)
                                                    for l in range(2)]) for r in range(size)]
        f_jf = b.frac("phys.jdot_force")
        c_cart = [b.lincomb("phys.cartesian_bias", [(bias[r], f_bias), (-jdot_force[r], f_jf)])
                  for r in range(size)]
        e_ep, e_ee = [], []
        if m:
            f_right = b.frac("phys.mass_solve.right")
            one = 1.0 if not b.fixed else 1 << f_right
            rhs = [[one if r == n + j else 0 * one for j in range(m)] for r in range(size)]
            columns, ok = linalg.gauss_jordan_solve(b, "phys.mass_solve", mass, f_m, rhs,
                                                    f_right)
            if not ok:
                return None
            e_ep = [[columns[i][j] for i in range(n)] for j in range(m)]
            e_ee = [[columns[n + l][j] for l in range(m)] for j in range(m)]
        return Cartesian(a_pp=a_cart[:n], a_ep=a_cart[n:], b_pp=b_pp, c_p=c_cart[:n],
                         c_e=c_cart[n:], e_ep=e_ep, e_ee=e_ee, jq_inverse=jq_inverse)

    # -- the estimator's residual and regressor --------------------------------------------
    def nominal_residual(self, geometry: Geometry, rates: Rates, x_dot, f_rate, x_dd, f_acc,
                         angles_rad, f_angle, torque, f_torque) -> list:
        """[tau; -Ks0 delta - Kd0 delta_dot] - (A0 x_dd + B0 x_dot + c0), "est.raw_residual"
        (``angles_rad``: the deflections' entries in radians, format ``f_angle``)."""
        b, n, size = self.b, self.n, self.k.size
        zero = 0 * x_dot[0]
        mass, bias = self.mass_and_bias(geometry, rates, zero, [zero] * n, 0 if b.fixed else None)
        f_m, f_bias = b.frac("phys.mass"), b.frac("phys.bias")
        out = []
        # each group of products in its own signal, then their sum (mixed formats in one
        # accumulator would overflow)
        f_ri, f_rd, f_rs = (b.frac(f"phys.residual_{name}")
                            for name in ("inertial", "damping", "spring"))
        for a in range(size):
            inertial = b.lincomb("phys.residual_inertial", [(mass[a][c], f_m, x_dd[c], f_acc)
                                                            for c in range(size)])
            terms = [(-inertial, f_ri), (-bias[a], f_bias)]
            if a < n:
                damping = b.lincomb("phys.residual_damping",
                                    [(*self.c_damping[a], x_dot[a], f_rate)])
                terms += [(torque[a], f_torque), (-damping, f_rd)]
            else:
                j = a - n
                spring = b.lincomb("phys.residual_spring",
                                   [(*self.c_minus_stiffness[j], angles_rad[a], f_angle)])
                damping = b.lincomb("phys.residual_damping",
                                    [(*self.c_minus_fict_damping[j], x_dot[a], f_rate)])
                terms += [(spring, f_rs), (damping, f_rd)]
            out.append(b.lincomb(RESIDUAL_SITE, terms))
        return out

    def regressor(self, geometry: Geometry, rates: Rates, x_dot, f_rate, x_dd, f_acc,
                  angles_rad, f_angle) -> list:
        """Phi, (n+m) x (1 + 2m + n): the model's sensitivity to theta (model.py)."""
        b, n, m, size = self.b, self.n, self.m, self.k.size
        tip = self.tip_acceleration(geometry, rates, x_dd, f_acc)
        f_j, f_ta = b.frac("phys.jacobian"), b.frac("phys.tip_acc")
        zero = 0.0 if not b.fixed else 0
        phi = [[zero] * (1 + 2 * m + n) for _ in range(size)]
        for a in range(size):
            phi[a][0] = b.lincomb(PHI_SITES[0], [(geometry.jacobian[0][a], f_j, tip[0], f_ta),
                                                 (geometry.jacobian[1][a], f_j, tip[1], f_ta)])
        for j in range(m):
            phi[n + j][1 + j] = b.lincomb(PHI_SITES[1], [(*self.c_stiffness[j],
                                                          angles_rad[n + j], f_angle)])
            phi[n + j][1 + m + j] = b.lincomb(PHI_SITES[2], [(x_dot[n + j], f_rate)])
        for i in range(n):
            phi[i][1 + 2 * m + i] = self.v_one_phi_bias
        return phi


def _negated(constant):
    """-(value, frac): the negated word (exact), the same format."""
    value, frac = constant
    return -value, frac
