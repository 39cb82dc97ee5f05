import numpy as np
import pytest
import scipy.integrate
import scipy.optimize
import scipy.stats
import torch

from common.planning import PlannerConfig
from common.policy import beta as beta_dist

CASES = [(0.3, 0.5), (1.0, 1.0), (1.0, 2.5), (2.5, 1.0), (4.0, 7.5), (0.8, 3.0), (50.0, 20.0)]


@pytest.mark.parametrize(("alpha", "beta"), CASES)
def test_log_prob_matches_scipy(alpha, beta):
    x = np.array([0.01, 0.2, 0.5, 0.77, 0.99])
    ours = beta_dist.log_prob(torch.tensor(alpha, dtype=torch.float64), torch.tensor(beta, dtype=torch.float64), torch.tensor(x))
    np.testing.assert_allclose(ours.numpy(), scipy.stats.beta(alpha, beta).logpdf(x), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize(("alpha", "beta"), CASES)
def test_entropy_matches_scipy(alpha, beta):
    ours = beta_dist.entropy(torch.tensor(alpha, dtype=torch.float64), torch.tensor(beta, dtype=torch.float64))
    assert float(ours) == pytest.approx(scipy.stats.beta(alpha, beta).entropy(), rel=1e-9, abs=1e-9)


def kl_by_quadrature(a1, b1, a2, b2):
    p, q = scipy.stats.beta(a1, b1), scipy.stats.beta(a2, b2)
    # Substituting x = sin²(θ) removes the integrable endpoint singularities of U-shaped densities.
    theta = np.linspace(0, np.pi / 2, 400_001)[1:-1]
    x = np.sin(theta) ** 2
    integrand = p.pdf(x) * (p.logpdf(x) - q.logpdf(x)) * 2 * np.sin(theta) * np.cos(theta)
    return scipy.integrate.trapezoid(integrand, theta)


@pytest.mark.parametrize(("alpha", "beta"), [(0.7, 0.9), (2.0, 3.0), (5.0, 1.5), (1.0, 1.0)])
@pytest.mark.parametrize(("prior_alpha", "prior_beta"), [(1.0, 2.5), (2.5, 1.0), (1.0, 1.0)])
def test_kl_matches_numerical_integration(alpha, beta, prior_alpha, prior_beta):
    t = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    ours = float(beta_dist.kl_divergence(t(alpha), t(beta), t(prior_alpha), t(prior_beta)))
    assert ours == pytest.approx(kl_by_quadrature(alpha, beta, prior_alpha, prior_beta), rel=1e-4, abs=1e-6)
    assert ours >= 0.0


def test_kl_against_itself_is_zero_and_matches_torch():
    a = torch.tensor([0.5, 2.0, 7.0], dtype=torch.float64)
    b = torch.tensor([0.9, 3.0, 1.2], dtype=torch.float64)
    np.testing.assert_allclose(beta_dist.kl_divergence(a, b, a, b).numpy(), 0.0, atol=1e-12)
    prior_a, prior_b = torch.full_like(a, 1.0), torch.full_like(a, 2.5)
    expected = torch.distributions.kl_divergence(torch.distributions.Beta(a, b), torch.distributions.Beta(prior_a, prior_b))
    np.testing.assert_allclose(beta_dist.kl_divergence(a, b, prior_a, prior_b).numpy(), expected.numpy(), rtol=1e-10)


def test_mode_covers_every_case():
    alpha = torch.tensor([3.0, 0.5, 4.0, 0.5, 1.0, 1.0, 2.0])
    beta = torch.tensor([2.0, 3.0, 0.5, 0.5, 1.0, 3.0, 1.0])
    expected = [2.0 / 3.0, 0.0, 1.0, 0.5, 0.5, 0.0, 1.0]
    np.testing.assert_allclose(beta_dist.mode(alpha, beta).numpy(), expected, rtol=1e-6)
    interior = scipy.optimize.minimize_scalar(lambda x: -scipy.stats.beta(3.0, 2.0).logpdf(x), bounds=(0, 1), method="bounded")
    assert float(beta_dist.mode(alpha, beta)[0]) == pytest.approx(interior.x, abs=1e-4)


def test_concentration_is_positive_and_finite_for_extreme_outputs():
    raw = torch.tensor([-1e4, -50.0, 0.0, 50.0, 1e6, float("inf")])
    values = beta_dist.concentration(raw)
    assert torch.all(values > 0) and torch.all(torch.isfinite(values))
    assert float(values[2]) == pytest.approx(np.log(2.0) + beta_dist.CONCENTRATION_MIN)
    # The extreme concentrations still give finite log-probs, entropies and KLs.
    a, b = values, values.flip(0)
    x = beta_dist.sample(a, b)
    for result in (beta_dist.log_prob(a, b, x), beta_dist.entropy(a, b), beta_dist.kl_divergence(a, b, torch.ones(6), torch.ones(6))):
        assert torch.all(torch.isfinite(result)), result


def test_samples_stay_inside_the_open_interval():
    torch.manual_seed(0)
    x = beta_dist.sample(torch.full((20000,), 0.2), torch.full((20000,), 0.3))
    assert float(x.min()) > 0.0 and float(x.max()) < 1.0
    assert torch.all(torch.isfinite(beta_dist.log_prob(torch.tensor(0.2), torch.tensor(0.3), x)))


@pytest.mark.parametrize(("alpha", "beta"), [(0.7, 2.0), (3.0, 1.5)])
def test_samples_follow_the_distribution(alpha, beta):
    torch.manual_seed(0)
    x = beta_dist.sample(torch.full((20000,), alpha), torch.full((20000,), beta))
    assert scipy.stats.kstest(x.double().numpy(), scipy.stats.beta(alpha, beta).cdf).pvalue > 1e-3


def test_rescaling_round_trips_to_the_action_bounds():
    # The plan mode's bounds are the planner's command ranges (paper §III-B); to_action is the one scaling.
    planner = PlannerConfig()
    low, high = torch.tensor([-3.2, -3.5]), torch.tensor([3.5, 3.5])
    assert (planner.accel_lon_range, planner.lateral_offset_range) == ((-3.2, 3.5), (-3.5, 3.5))
    unit = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.5, 0.25]])
    action = beta_dist.to_action(unit, low, high)
    np.testing.assert_allclose(action[0].numpy(), [-3.2, -3.5])
    np.testing.assert_allclose(action[1].numpy(), [3.5, 3.5])
    np.testing.assert_allclose(action[2].numpy(), [0.15, -1.75], rtol=1e-6)
    np.testing.assert_allclose(beta_dist.to_unit(action, low, high).numpy(), unit.numpy(), atol=1e-6)
