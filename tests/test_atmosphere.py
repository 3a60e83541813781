"""Facts about precomputed atmospheric scattering (kernels/atmosphere.py).

Tables here are tiny (under 0.4 s each; the two convergence checks about 1 s) so the whole
file stays fast; accuracy numbers quoted for the named presets were measured separately and
are in the module docstrings.
"""

import dataclasses

import numpy as np
import pytest

from kernels import atmosphere as atm
from kernels.solar import sun_direction

from geometry import upper_hemisphere

TINY = atm.TableSizes(16, 32, 6, 16, 8, 4, 8, 16, 12, 48)
SMALL = atm.TableSizes(32, 64, 8, 32, 8, 8, 8, 16, 24, 64)
EARTH = atm.PRESETS["earth"]
RB, RT = EARTH.bottom_radius, EARTH.top_radius


@pytest.fixture(scope="module")
def earth():
    return atm.precompute(EARTH, SMALL, keep_orders=True)


def tent_column(h, center, half_width):
    """Analytic integral of the ozone tent max(0, 1 - |z - c| / w) from altitude h upwards."""
    lo, hi = center - half_width, center + half_width
    if h <= lo:
        return half_width
    if h < center:
        return half_width - (h - lo) ** 2 / (2 * half_width)
    if h < hi:
        return (hi - h) ** 2 / (2 * half_width)
    return 0.0


def vertical_optical_depth(p, h):
    top = p.top_radius - p.bottom_radius
    exp_col = lambda scale: scale * (np.exp(-h / scale) - np.exp(-top / scale))  # noqa: E731
    return (np.asarray(p.rayleigh_scattering) * exp_col(p.rayleigh_scale_height)
            + np.asarray(p.mie_extinction) * exp_col(p.mie_scale_height)
            + np.asarray(p.ozone_absorption) * tent_column(h, p.ozone_center, p.ozone_half_width))


def test_vertical_transmittance_is_exp_of_the_analytic_optical_depth(earth):
    m = earth.mapping
    nodes, _ = m.r_of_x(np.linspace(0.0, 1.0, SMALL.transmittance_r))
    for r in nodes[[0, 1, 5, 17, 31]]:
        expected = np.exp(-vertical_optical_depth(EARTH, r - RB))
        got = earth.transmittance_to_top(np.array([r]), np.array([1.0]))[0]
        # Gauss-Legendre is exact to 1e-12 on the exponentials; the ozone tent's kinks cost 4e-5.
        np.testing.assert_allclose(got, expected, rtol=1e-4)
    # Between r nodes the table interpolates; at 1.5 km the error stays below 0.1%.
    got = earth.transmittance_to_top(np.array([RB + 1500.0]), np.array([1.0]))[0]
    np.testing.assert_allclose(got, np.exp(-vertical_optical_depth(EARTH, 1500.0)), rtol=1e-3)
    # Earth's zenith transmittance at sea level: about 0.92 red, 0.68 blue.
    t0 = earth.transmittance_to_top(np.array([RB]), np.array([1.0]))[0]
    assert 0.90 < t0[0] < 0.95 and 0.73 < t0[2] < 0.80


def test_every_preset_keeps_grazing_rays_from_altitude_within_one_percent_of_the_exact_transmittance():
    # From 50 km, rays just above the ground's horizon cross the dense air near the tangent
    # point: optical depth is steep in mu there. Measured on 64 mu nodes ('draft' before):
    # 11% off; on the presets' 256 nodes 0.4% ('draft'), 0.3% ('preview', 'production').
    t, w = np.polynomial.legendre.leggauss(1024)  # within 1e-5 of 2048 nodes here

    def exact(r, mu):
        length = atm.distance_to_top(r, mu, RT)
        d = length[:, None] * 0.5 * (t + 1)
        rr = np.sqrt(d * d + 2 * r * mu[:, None] * d + r * r)
        return np.exp(-np.einsum("kj,kjc->kc", 0.5 * length[:, None] * w, atm._extinction(EARTH, rr - RB)))

    for name in ("draft", "preview"):
        preset = atm.TABLE_PRESETS[name]
        sizes = dataclasses.replace(TINY, transmittance_r=preset.transmittance_r, transmittance_mu=preset.transmittance_mu,
                                    transmittance_samples=preset.transmittance_samples)
        tables = atm.precompute(EARTH, sizes)
        for h in (5e3, 20e3, 50e3):
            r = RB + h
            mu_h = -np.sqrt(1 - (RB / r) ** 2)
            mu = mu_h + 1e-6 + (1 - mu_h) * np.linspace(0.0, 1.0, 48) ** 2
            expected = exact(r, mu)
            keep = expected > 1e-3
            got = tables.transmittance_to_top(np.full(mu.shape, r), mu)
            np.testing.assert_allclose(got[keep], expected[keep], rtol=0.01, err_msg=f"{name}, {h:g} m")


def graded_sphere_integral(f):
    """Integral over the sphere of f(mu) (azimuth-independent), panels graded towards mu = 1."""
    edges = np.unique(np.concatenate([[-1.0, 0.0], 1.0 - np.logspace(0, -12, 40), [1.0]]))
    t, w = np.polynomial.legendre.leggauss(16)
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        mu = 0.5 * (a + b) + 0.5 * (b - a) * t
        total += np.sum(f(mu) * w) * 0.5 * (b - a)
    return 2 * np.pi * total


@pytest.mark.parametrize("g", [0.0, 0.3, 0.76, 0.8, 0.9, 0.99, 0.999])
def test_phase_functions_integrate_to_one_and_have_the_closed_form_mean_cosine(g):
    assert graded_sphere_integral(atm.rayleigh_phase) == pytest.approx(1.0, rel=1e-12)
    assert graded_sphere_integral(lambda mu: atm.cornette_shanks_phase(mu, g)) == pytest.approx(1.0, rel=1e-9)
    mean_cos = graded_sphere_integral(lambda mu: mu * atm.cornette_shanks_phase(mu, g))
    assert mean_cos == pytest.approx(3 * g * (4 + g * g) / (5 * (2 + g * g)), abs=1e-9)
    assert atm.mean_cosine_cornette_shanks(g) == pytest.approx(mean_cos, abs=1e-9)
    if 0.2 < g < 0.95:
        assert mean_cos > g + 0.02  # the (1 + mu^2) factor: Cornette-Shanks is more forward than HG(g)


@pytest.mark.parametrize("g", [0.8, 0.999])
def test_density_quadrature_is_renormalised_so_a_sharp_mie_lobe_keeps_its_energy(g):
    # A fixed direction rule misses most of a g = 0.999 lobe (measured: 8 x 16 nodes about the
    # vertical sum it to 0.006 with the sun 30 deg up): the density step divides each phase row
    # by its sum, so a uniform unit incident field scatters exactly beta_R rho_R + (1 - f)
    # beta_M rho_M (f: the delta-M forward fraction, 0 for g <= 0.9), and a unit sky gives
    # irradiance pi.
    dirs, w = atm._zenith_quadrature(8, 16)
    assert w.sum() == pytest.approx(4 * np.pi, rel=1e-12)
    assert abs(np.sum(atm.cornette_shanks_phase(dirs @ sun_direction(30.0, 0.0), 0.999) * w) - 1.0) > 0.5
    g_ms, forward = atm.delta_m_truncation(g)
    assert (g_ms, forward) == (0.8, 0.0) if g == 0.8 else (g_ms == 0.9 and forward > 0.9)
    # The truncated lobe keeps the mean cosine: f + (1 - f) <cos>(g') = <cos>(g).
    assert forward + (1 - forward) * atm.mean_cosine_cornette_shanks(g_ms) == pytest.approx(
        atm.mean_cosine_cornette_shanks(g), abs=1e-12)
    pre = atm._Precomputation(dataclasses.replace(EARTH, mie_g=g), TINY)
    pre.tables = atm.precompute(EARTH, TINY)
    unit_sky = lambda r, mu, mu_s, nu, ground: np.ones(np.shape(r) + (3,))  # noqa: E731
    J = pre.density(*pre.incident_field(unit_sky, lambda mu_s: np.zeros(np.shape(mu_s) + (3,))))
    E = pre.horizontal_irradiance(unit_sky)
    rho_r, rho_m, _ = atm._densities(pre.p, pre.r - RB)
    expected = rho_r[:, None] * pre.beta_r + (1 - forward) * rho_m[:, None] * pre.beta_m
    np.testing.assert_allclose(J, np.broadcast_to(expected[:, None, None, None, :], J.shape), rtol=1e-12)
    np.testing.assert_allclose(E, np.pi, rtol=1e-12)


def test_density_rule_converges_with_the_sun_high():
    # The density's incident light jumps at the horizon from sky to ground; a rule split there
    # converges fast wherever the sun is. Max relative change of the ground sky over views from
    # 0.5 to 89 deg, 12 x 24 against 32 x 64 nodes: measured 0.11% (sun 90), 0.11% (45),
    # 0.65% (5). The sun-centred rule used before: 10%, 8%, 1.3% (it cut the horizon through
    # its sparse outer rings).
    e, a = np.meshgrid([0.5, 2, 5, 10, 20, 45, 70, 89], np.arange(0.0, 360.0, 30.0), indexing="ij")
    views = sun_direction(e.ravel(), a.ravel())
    coarse, fine = (atm.precompute(EARTH, dataclasses.replace(TINY, direction_theta=n, direction_phi=2 * n))
                    for n in (12, 32))
    for elevation, tolerance in ((90.0, 0.005), (45.0, 0.005), (5.0, 0.015)):
        sun = sun_direction(elevation, 0.0)
        np.testing.assert_allclose(atm.sky_radiance(coarse, 0.0, views, sun), atm.sky_radiance(fine, 0.0, views, sun),
                                   rtol=tolerance, err_msg=f"sun at {elevation:g} deg")


def test_geometric_lerp_is_exact_on_exponentials_bounded_and_continuous_at_zero():
    t = np.linspace(0.0, 1.0, 11)
    a, b = np.full(11, 1.0), np.full(11, 1e-2)
    np.testing.assert_allclose(atm._geometric_lerp(a, b, t), 1e-2 ** t, rtol=1e-4)  # up to the 1e-6 floor
    for lo in (0.0, 1e-12, 1e-8):
        got = atm._geometric_lerp(np.full(11, lo), np.full(11, 2.0), t)
        assert np.all(got >= lo) and np.all(got <= 2.0)
        assert got[-1] == pytest.approx(2.0, rel=1e-14) and got[0] == pytest.approx(lo, rel=1e-12, abs=1e-18)
    # A node of exactly 0 and one of 1e-12 (relative) give nearly the same curve.
    np.testing.assert_allclose(atm._geometric_lerp(np.zeros(11), np.ones(11), t),
                               atm._geometric_lerp(np.full(11, 1e-12), np.ones(11), t), rtol=1e-5, atol=1e-11)


def test_twilight_ground_irradiance_between_mu_s_nodes_matches_a_finer_table():
    # Below the horizon the sky falls ~10x per node of a 16-node mu_s axis: lookups there are
    # geometric. Against a 64-node axis, at its nodes from -10 to 0 deg: measured 12.8% at
    # worst (5.2% RMS) on 16 nodes; a linear lerp was 148% (57% RMS).
    coarse = atm.precompute(EARTH, dataclasses.replace(TINY, scattering_mu_s=16))
    fine = atm.precompute(EARTH, dataclasses.replace(TINY, scattering_mu_s=64))
    nodes = np.degrees(np.arcsin(fine.mapping.mu_s_of_x(np.linspace(0.0, 1.0, 64))))
    suns = sun_direction(nodes[(nodes > -10.0) & (nodes < 0.0)], 0.0)
    rel = atm.sky_irradiance(coarse, 0.0, suns) / atm.sky_irradiance(fine, 0.0, suns) - 1
    assert np.max(np.abs(rel)) < 0.2 and np.sqrt(np.mean(rel ** 2)) < 0.08
    # Above the horizon lookups stay linear (node interval wholly below the horizon only).
    mu_s = coarse.mapping.mu_s_of_x(np.linspace(0.0, 1.0, 16))
    np.testing.assert_array_equal(coarse.twilight, mu_s[1:] <= 0.0)
    assert coarse.twilight[0] and not coarse.twilight[-1]


def test_ground_irradiance_is_smooth_in_g_up_to_one():
    # Energy stays put as the Mie lobe sharpens: the sky's ground irradiance (sun overhead)
    # changes by under 2% from g = 0.8 to 0.999 (measured 0.7%).
    up = np.array([0.0, 0.0, 1.0])
    values = [atm.sky_irradiance(atm.precompute(dataclasses.replace(EARTH, mie_g=g), TINY), 0.0, up)[0]
              for g in (0.8, 0.95, 0.999)]
    np.testing.assert_allclose(values[1], values[0], rtol=0.02)
    np.testing.assert_allclose(values[2], values[0], rtol=0.02)


def test_multiple_scattering_orders_add_up_and_each_is_smaller_than_the_last(earth):
    np.testing.assert_allclose(earth.order_scattering.sum(axis=0), earth.multiple, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(earth.order_irradiance.sum(axis=0), earth.irradiance, rtol=1e-12)
    radiance = earth.order_radiance  # (orders, 3), mean over the table
    assert radiance.shape == (EARTH.scattering_orders, 3)
    ratio = radiance[1:] / radiance[:-1]
    assert np.all(ratio < 0.6)  # measured 0.12-0.37 (red dies fastest)
    irradiance = earth.order_irradiance[:, 0].mean(axis=1)  # at the ground, over sun positions
    assert np.all(irradiance[1:] < irradiance[:-1])
    # Blue is scattered most, so its higher orders die slowest.
    assert ratio[-1, 2] > ratio[-1, 0]


def test_sky_radiance_integrated_over_the_hemisphere_is_the_ground_irradiance_table(earth):
    # E(mu_s) = integral of L(w) cos dw over the upper hemisphere, the sun disc excluded: the
    # irradiance table and sky_radiance describe the same sky. Checked at the table's own mu_s
    # nodes (between them the table's linear interpolation adds up to 2% on these 8 nodes).
    # The sun-centred density rule used to do this integral and straddled the horizon with
    # its sparse outer rings: -6.7% red with the sun overhead on these tables (+8.2% on
    # 'draft'). Measured now: 0.05% overhead, 0.36% at worst (5 deg).
    dirs, dw, mu = upper_hemisphere()
    w = dw * mu  # cosine weights
    mu_s = earth.mapping.mu_s_of_x(np.linspace(0.0, 1.0, SMALL.scattering_mu_s))
    for elevation in np.degrees(np.arcsin(mu_s)):
        sun = sun_direction(elevation, 137.0)
        integral = np.sum(atm.sky_radiance(earth, 0.0, dirs, sun) * w[:, None], axis=0)
        table = atm.sky_irradiance(earth, 0.0, sun)[0]
        tolerance = 1e-3 if elevation > 89.0 else 5e-3
        np.testing.assert_allclose(table, integral, rtol=tolerance, err_msg=f"sun at {elevation:.2f} deg")


def test_single_scattering_matches_a_brute_force_integral_at_the_ground(earth):
    def tau_along(r, mu, length, n=200):
        """Optical depth along rays (K,) from (r, mu) over length: (K, 3), Gauss-Legendre."""
        t, w = np.polynomial.legendre.leggauss(n)
        d = length[:, None] * 0.5 * (t + 1)
        rr = np.sqrt(d * d + 2 * (r * mu)[:, None] * d + (r * r)[:, None])
        return np.einsum("kn,knc->kc", 0.5 * w * length[:, None], atm._extinction(EARTH, rr - RB))

    def brute(mu, mu_s, nu, n=160):
        length = atm.distance_to_top(RB, mu, RT)
        t, w = np.polynomial.legendre.leggauss(n)
        d = length * 0.5 * (t + 1)
        rd = np.sqrt(d * d + 2 * RB * mu * d + RB * RB)
        musd = (RB * mu_s + d * nu) / rd
        lit = ~atm.ray_hits_ground(rd, musd, RB)
        tau = tau_along(np.full(n, RB), np.full(n, mu), d) + tau_along(rd, musd, atm.distance_to_top(rd, musd, RT))
        rho_r, rho_m, _ = atm._densities(EARTH, rd - RB)
        beta = (rho_r[:, None] * np.asarray(EARTH.rayleigh_scattering) * atm.rayleigh_phase(nu)
                + rho_m[:, None] * EARTH.mie_scattering * atm.cornette_shanks_phase(nu, EARTH.mie_g))
        return np.sum((np.exp(-tau) * beta * lit[:, None]) * (0.5 * w * length)[:, None], axis=0) * np.asarray(
            EARTH.solar_irradiance)

    sun = sun_direction(30.0, 180.0)
    for el, az in ((90.0, 0.0), (45.0, 180.0), (10.0, 90.0), (2.0, 0.0)):
        v = sun_direction(el, az)
        ax = earth.scattering_axes(np.array([RB]), np.array([v[2]]), np.array([sun[2]]), np.array([v @ sun]),
                                   np.array([False]))
        table = (atm._interpolate(earth.rayleigh_single, ax) * atm.rayleigh_phase(v @ sun)
                 + atm._interpolate(earth.mie_single, ax) * atm.cornette_shanks_phase(v @ sun, EARTH.mie_g))[0]
        # SMALL tables: within 3% (measured 1.5%); 'preview' is within 0.2%.
        np.testing.assert_allclose(table, brute(v[2], sun[2], v @ sun), rtol=0.03)


def test_optically_thin_rayleigh_sky_matches_the_closed_form():
    # beta -> 0: T = 1, so zenith radiance with the sun overhead is F beta P_R(1) H (1 - e^(-Z/H)).
    beta = (1e-9, 2e-9, 4e-9)
    thin = dataclasses.replace(EARTH, rayleigh_scattering=beta, mie_extinction=(0.0,) * 3,
                               ozone_absorption=(0.0,) * 3, ground_albedo=(0.0,) * 3, scattering_orders=2)
    tables = atm.precompute(thin, TINY)
    up = np.array([[0.0, 0.0, 1.0]])
    got = atm.sky_radiance(tables, 0.0, up, up[0])[0]
    h = thin.rayleigh_scale_height
    expected = (np.asarray(thin.solar_irradiance) * np.asarray(beta) * atm.rayleigh_phase(1.0)
                * h * (1 - np.exp(-(RT - RB) / h)))
    np.testing.assert_allclose(got, expected, rtol=2e-3)
    # Multiple scattering is second order in beta: negligible here.
    assert np.all(tables.multiple.max() < 1e-3 * tables.rayleigh_single.max())


def test_earth_zenith_sky_is_blue_and_the_low_sun_is_red(earth):
    up = np.array([[0.0, 0.0, 1.0]])
    zenith = atm.sky_radiance(earth, 0.0, up, sun_direction(40.0, 180.0))[0]
    assert zenith[2] > zenith[1] > zenith[0] > 0
    high = atm.sun_irradiance(earth, 0.0, sun_direction(60.0, 0.0))[0]
    low = atm.sun_irradiance(earth, 0.0, sun_direction(3.0, 0.0))[0]
    assert (low[0] / low[2]) > 2 * (high[0] / high[2])
    assert np.all(atm.sun_irradiance(earth, 0.0, sun_direction(-5.0, 0.0)) == 0.0)  # set
    # Sun transmittance overhead is the vertical transmittance.
    np.testing.assert_allclose(atm.sun_transmittance(earth, 0.0, up[0])[0],
                               earth.transmittance_to_top(np.array([RB]), np.array([1.0]))[0], rtol=1e-12)


def all_directions(n=24):
    el = np.repeat(np.linspace(-90, 90, n), n)
    az = np.tile(np.linspace(0, 360, n, endpoint=False), n)
    return sun_direction(el, az)


@pytest.mark.parametrize("sun_elevation", [45.0, 0.0, -5.0, -30.0, -90.0])
@pytest.mark.parametrize("view", ["ground", "below ground", "altitude", "top", "space"])
def test_extremes_give_finite_non_negative_radiance(earth, sun_elevation, view):
    pos = {"ground": 0.0, "below ground": -50.0, "altitude": 12000.0, "top": RT - RB, "space": 1e8}[view]
    dirs = all_directions()
    with np.errstate(invalid="raise", divide="raise"):
        radiance, transmittance = atm.sky_radiance(earth, pos, dirs, sun_direction(sun_elevation, 30.0),
                                                   return_transmittance=True)
        sun_t = atm.sun_transmittance(earth, pos, sun_direction(sun_elevation, 30.0))
        sky_e = atm.sky_irradiance(earth, pos, sun_direction(sun_elevation, 30.0))
    for a in (radiance, transmittance, sun_t, sky_e):
        assert np.all(np.isfinite(a)) and np.all(a >= 0)
    assert np.all(transmittance <= 1.0)


def test_rays_from_space_that_miss_the_atmosphere_see_nothing_and_lose_nothing(earth):
    far = 1e8  # 100 000 km above the ground: the planet subtends ~3.7 deg
    dirs = all_directions(40)
    radiance, transmittance = atm.sky_radiance(earth, far, dirs, sun_direction(20.0, 0.0), return_transmittance=True)
    to_planet = -np.array([0.0, 0.0, 1.0])
    half_angle = np.arcsin(RT / (RB + far))
    misses = dirs @ to_planet < np.cos(half_angle) - 1e-9
    assert misses.sum() > 0.9 * len(dirs)
    assert np.all(radiance[misses] == 0.0) and np.all(transmittance[misses] == 1.0)
    # Looking straight down at the day side from space, the viewer sees the lit air.
    down, t_down = atm.sky_radiance(earth, far, to_planet[None, :], sun_direction(60.0, 0.0),
                                    return_transmittance=True)
    assert np.all(down > 0) and np.all(t_down == 0.0)  # the ray ends on the ground
    # A viewer in space sees the sun unattenuated unless the sun ray crosses the planet.
    assert np.all(atm.sun_transmittance(earth, far, sun_direction(10.0, 0.0)) == 1.0)
    assert np.all(atm.sun_transmittance(earth, far, sun_direction(-90.0, 0.0)) == 0.0)


def test_no_horizon_stripe_radiance_is_continuous_across_the_horizon():
    # 16 r nodes (the 'preview' count) so the ground half is resolved near the ground.
    tables = atm.precompute(EARTH, atm.TableSizes(32, 64, 16, 32, 8, 4, 8, 16, 24, 64))
    sun = sun_direction(15.0, 180.0)
    for altitude in (0.0, 1000.0, 10000.0):
        r = RB + altitude
        horizon = np.degrees(np.arcsin(-atm.rho_of(r, RB) / r))
        offsets = np.array([-1e-3, -1e-6, 0.0, 1e-9, 1e-6, 1e-3, 1e-2, 0.05, 0.1, 0.2])
        radiance = atm.sky_radiance(tables, altitude, sun_direction(horizon + offsets, 90.0), sun)
        above = radiance[3:]
        # Above the horizon radiance changes smoothly: no texel spike next to the last node
        # (measured: at most 1.2% per 0.1 deg, the sky's own gradient).
        steps = np.abs(np.diff(above, axis=0)) / above[:-1]
        assert steps.max() < 0.02
        # The horizon ray itself lands in one half or the other, and agrees with its neighbours.
        nearest = radiance[1] if altitude > 0 else above[0]
        assert np.min(np.abs(radiance[2] - np.stack([nearest, above[0]])) / above[0]) < 0.01
        if altitude > 0:
            # Below the horizon the ray stops on the ground, so the only jump is the light of the
            # air beyond the tangent point, seen through the transmittance T_t to that point:
            # jump ~ T_t. Measured at 1 km: (0.349, 0.160, 0.021) against T_t (0.361, 0.156,
            # 0.019); a brute-force single-scattering integral agrees. No stripe: nothing more.
            mu_h = -atm.rho_of(r, RB) / r
            t_tangent = np.exp(-(tables.tau(r, mu_h) - tables.tau(RB, 0.0)))
            jump = (above[0] - radiance[1]) / above[0]
            assert np.all(jump > 0.5 * t_tangent - 0.01) and np.all(jump < 1.2 * t_tangent + 0.01)


def test_mie_g_near_one_stays_finite_and_the_sky_stays_below_the_sun():
    tables = atm.precompute(dataclasses.replace(EARTH, mie_g=0.999), TINY)
    for a in (tables.rayleigh_single, tables.mie_single, tables.multiple, tables.irradiance):
        assert np.all(np.isfinite(a)) and np.all(a >= 0)
    up = np.array([0.0, 0.0, 1.0])
    sky = atm.sky_irradiance(tables, 0.0, up)[0]
    direct = atm.sun_irradiance(tables, 0.0, up)[0]
    assert np.all(sky < 0.5 * direct)
    # Looking 1 degree off the sun the forward lobe is enormous, but finite.
    near_sun = atm.sky_radiance(tables, 0.0, sun_direction(89.0, 0.0)[None, :], up)
    assert np.all(np.isfinite(near_sun)) and np.all(near_sun > 0)


@pytest.mark.parametrize("bottom", [100e3, 6.36e9])
def test_tiny_and_huge_planets_keep_earths_vertical_column(bottom):
    planet = dataclasses.replace(EARTH, bottom_radius=bottom, top_radius=bottom + 60e3)
    tables = atm.precompute(planet, TINY)
    for a in (tables.optical_depth, tables.rayleigh_single, tables.mie_single, tables.multiple, tables.irradiance):
        assert np.all(np.isfinite(a)) and np.all(a >= 0)
    # The vertical column does not depend on the planet's size (same profiles).
    t_up = tables.transmittance_to_top(np.array([bottom]), np.array([1.0]))[0]
    np.testing.assert_allclose(t_up, np.exp(-vertical_optical_depth(EARTH, 0.0)), rtol=1e-4)
    up = np.array([[0.0, 0.0, 1.0]])
    radiance = atm.sky_radiance(tables, 0.0, all_directions(12), sun_direction(30.0, 0.0))
    assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0)
    assert atm.sky_radiance(tables, 0.0, up, sun_direction(30.0, 0.0))[0, 2] > 0


def test_a_huge_planet_tends_to_the_plane_parallel_earth(earth):
    # 1000 x Earth's radius: the zenith sky differs from Earth's by little. Measured 5.8% (blue):
    # on a huge planet the distance mapping spends its mu nodes near the horizon.
    huge = atm.precompute(dataclasses.replace(EARTH, bottom_radius=6.36e9, top_radius=6.36e9 + 60e3), SMALL)
    up = np.array([[0.0, 0.0, 1.0]])
    sun = sun_direction(50.0, 0.0)
    np.testing.assert_allclose(atm.sky_radiance(huge, 0.0, up, sun), atm.sky_radiance(earth, 0.0, up, sun), rtol=0.08)


def test_float64_and_factored_differences_survive_where_float32_cancels():
    r = RB + 1.0  # one metre above the ground
    exact = np.sqrt(1.0 * (2 * RB + 1.0))
    assert atm.rho_of(r, RB) == pytest.approx(exact, rel=1e-12)
    r32, rb32 = np.float32(r), np.float32(RB)
    naive32 = np.sqrt(r32 * r32 - rb32 * rb32)
    factored32 = np.sqrt((r32 - rb32) * (r32 + rb32))
    assert abs(naive32 - exact) / exact > 3e-3  # measured 0.54%: r^2 - rb^2 cancels in float32
    assert abs(factored32 - exact) / exact < 1e-6
    # 30 cm up, float32 cannot even hold r (spacing 0.5 m): the module works in float64.
    r = RB + 0.3
    assert abs(np.float32(r) - RB - 0.3) > 0.1
    assert atm.rho_of(r, RB) == pytest.approx(np.sqrt(0.3 * (2 * RB + 0.3)), rel=1e-9)
    # Distance to the top from 1 mm below it, looking up, is 1 mm (the naive root cancels).
    # (1e-6 is the float64 spacing of r itself, relative to a millimetre.)
    assert atm.distance_to_top(RT - 1e-3, 1.0, RT) == pytest.approx(1e-3, rel=1e-6)
    assert atm.distance_to_ground(RB + 1e-3, -1.0, RB) == pytest.approx(1e-3, rel=1e-6)
    # Inputs in float32 are promoted: a 0.5 m viewer gets the float64 answer.
    tables = atm.precompute(EARTH, TINY)
    dirs = all_directions(10)
    sun = sun_direction(20.0, 10.0)
    np.testing.assert_allclose(atm.sky_radiance(tables, np.float32(0.5), dirs.astype(np.float32), sun.astype(np.float32)),
                               atm.sky_radiance(tables, 0.5, dirs, sun), rtol=1e-5, atol=1e-12)


def test_cache_round_trips_and_is_keyed_by_parameters_and_sizes(tmp_path):
    first = atm.precompute(EARTH, TINY, cache_dir=str(tmp_path))
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    again = atm.precompute(EARTH, TINY, cache_dir=str(tmp_path))
    np.testing.assert_allclose(again.multiple, first.multiple, rtol=1e-6)
    np.testing.assert_array_equal(again.optical_depth, first.optical_depth)
    assert EARTH.key() == atm.AtmosphereParameters().key()
    assert dataclasses.replace(EARTH, mie_g=0.76).key() != EARTH.key()
    assert TINY.key() != SMALL.key()
    assert len({p.key() for p in atm.PRESETS.values()}) == len(atm.PRESETS)
    atm.precompute(dataclasses.replace(EARTH, ground_albedo=(0.3,) * 3), TINY, cache_dir=str(tmp_path))
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_earth_defaults_match_the_reference_demo():
    np.testing.assert_allclose(EARTH.rayleigh_scattering, (5.802e-6, 13.558e-6, 33.100e-6), rtol=1e-3)
    assert (EARTH.bottom_radius, EARTH.top_radius, EARTH.mie_g, EARTH.scattering_orders) == (6360e3, 6420e3, 0.8, 4)
    np.testing.assert_allclose(EARTH.mie_scattering, 0.9 * 4.44e-6)
    assert EARTH.mu_s_min == pytest.approx(np.cos(np.radians(102.0)))
    assert set(atm.TABLE_PRESETS) == {"draft", "preview", "production"}
    assert set(atm.PRESETS) == {"earth", "hazy", "polluted", "mars", "alien"}


def test_mars_dust_gives_a_butterscotch_noon_sky():
    tables = atm.precompute("mars", TINY)
    zenith = atm.sky_radiance(tables, 0.0, np.array([[0.0, 0.0, 1.0]]), sun_direction(60.0, 0.0))[0]
    assert zenith[0] > zenith[2] > 0  # red over blue, unlike Earth
