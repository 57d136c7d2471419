"""Both construction methods: structure of the result, the paper's steps, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from shared import construction as C
from shared.dataset import Demonstration
from shared.manifold import RADIUS_DIM, TIME_DIM
from shared.synthetic import make_dataset


def test_paper_stacks_radius_in_cm_without_training(built, small_dataset):
    c = built["paper"]
    m = c.manifold
    assert m.method == "paper" and not m.is_periodic
    X, ids = m.ukr.X_, m.ukr.sequence_ids_
    radius_of = {s.sequence_id: s.radius_cm for s in small_dataset.sequences}
    # dim 1 is the radius in cm, exactly, for every sample of every sequence
    np.testing.assert_array_equal(X[:, RADIUS_DIM], [radius_of[int(i)] for i in ids])
    assert m.radius_scale == 1.0 and float(m.radius_to_latent(2.25)) == 2.25
    assert m.ukr.n_iter_ == 0  # the stacked 2-D manifold is not trained
    # 1 fit per sequence: first sequence, then one retraining per added sequence
    assert c.fits == len(small_dataset.sequences)
    assert c.n_samples == sum(len(s) for s in small_dataset.sequences)


def test_paper_first_sequence_starts_equidistant(small_dataset):
    first = small_dataset.sequences[0]
    cfg = C.PaperConfig(max_iter=0)  # no optimisation: the initialisation itself
    groups = {1.5: [first], 2.0: [small_dataset.sequences[2]]}  # build_paper does not validate
    c = C.build_paper(groups, cfg)
    t = c.sequence_latents[first.sequence_id]
    np.testing.assert_allclose(t, np.linspace(*cfg.init_interval, len(first)), atol=1e-12)


def test_paper_projection_synchronises_in_time(small_dataset):
    """A later sequence is projected into the current manifold in sample order."""
    from shared.ukr import UKR

    s0, s1 = small_dataset.sequences[0], small_dataset.sequences[1]
    m = UKR(init="given", max_iter=50).fit(
        s0.postures, X0=np.linspace(0, 10, len(s0))[:, None], sequence_ids=np.zeros(len(s0))
    )
    x = C.project_sequence(m, s1.postures, 0.3)[:, 0]
    assert x.shape == (len(s1),)
    assert np.all(np.diff(x) > 0)
    assert m.latent_min_[0] <= x.min() and x.max() <= m.latent_max_[0]


def test_structured_is_periodic_with_tied_radius(built, small_dataset):
    m = built["structured"].manifold
    assert m.method == "structured" and m.is_periodic and m.period == 1.0
    X, ids = m.ukr.X_, m.ukr.sequence_ids_
    radius_of = {s.sequence_id: s.radius_cm for s in small_dataset.sequences}
    scale = m.radius_scale
    assert scale == pytest.approx(3.0)  # radii 0.5 cm apart -> 1.5 bandwidths
    np.testing.assert_allclose(X[:, RADIUS_DIM], [scale * radius_of[int(i)] for i in ids])
    np.testing.assert_allclose(
        m.latent_to_radius(X[:, RADIUS_DIM]), [radius_of[int(i)] for i in ids]
    )
    assert np.all((X[:, TIME_DIM] >= 0) & (X[:, TIME_DIM] < 1.0))


@pytest.mark.parametrize("method", ["paper", "structured"])
def test_time_increases_along_every_sequence(built, method):
    c = built[method]
    period = c.manifold.period
    for sid, t in c.sequence_latents.items():
        d = np.diff(t)
        if period is not None:
            d = np.mod(d + period / 2, period) - period / 2
        assert np.all(d > 0), f"{method}: sequence {sid} goes back in time"


def test_structured_border_jump_is_several_times_smaller(built):
    from shared.evaluation import border_jump

    radii = built["paper"].radii_cm
    paper, _ = border_jump(built["paper"].manifold, radii)
    structured, _ = border_jump(built["structured"].manifold, radii)
    assert structured * 3 < paper


def test_deterministic(small_dataset, built):
    again = C.build(small_dataset, "structured")
    np.testing.assert_array_equal(again.manifold.ukr.X_, built["structured"].manifold.ukr.X_)


# --- bad input: a clear error before any training -----------------------------------------
def _seq(i, radius, n=10, d=24, value=0.1):
    return Demonstration(i, radius, np.full((n, d), value) + 0.01 * np.arange(n)[:, None],
                    np.arange(n) * 0.1, np.zeros(n))  # fmt: skip


class _Loose:
    """A sequence-like object that skips Sequence's own checks (as a raw demo could)."""

    def __init__(self, i, radius, postures):
        self.sequence_id, self.radius_cm, self.postures = i, radius, np.asarray(postures)


def _no_training(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("training started")

    monkeypatch.setattr(C, "_fit", fail)


@pytest.mark.parametrize("method", ["paper", "structured"])
def test_single_radius_is_refused(monkeypatch, method):
    _no_training(monkeypatch)
    with pytest.raises(C.ConstructionError, match="at least 2 different radii") as exc:
        C.build([_seq(0, 2.0), _seq(1, 2.0)], method)
    assert exc.value.field == "radius_cm"


@pytest.mark.parametrize("method", ["paper", "structured"])
def test_too_few_sequences_for_a_radius(monkeypatch, method):
    _no_training(monkeypatch)
    seqs = [_seq(0, 1.5), _seq(1, 1.5), _seq(2, 2.0)]
    with pytest.raises(
        C.ConstructionError, match=r"too few sequences for radius \(2.0 cm: 1\)"
    ) as exc:
        C.build(seqs, method)
    assert exc.value.field == "radius_cm"
    assert C.validate(seqs, method, min_per_radius=1)  # allowed when asked for


def test_different_dimensions_and_nan(monkeypatch):
    _no_training(monkeypatch)
    mixed = [_Loose(0, 1.5, np.zeros((10, 24))), _Loose(1, 2.0, np.zeros((10, 20)))]
    with pytest.raises(C.ConstructionError, match="different posture dimensions") as exc:
        C.build(mixed, "structured")
    assert exc.value.field == "postures"
    bad = np.zeros((10, 24))
    bad[3, 5] = np.nan
    with pytest.raises(C.ConstructionError, match="sequence 1: postures contain NaN"):
        C.build([_Loose(0, 1.5, np.zeros((10, 24))), _Loose(1, 2.0, bad)], "paper")


def test_unknown_method_empty_and_short(monkeypatch):
    _no_training(monkeypatch)
    with pytest.raises(C.ConstructionError, match="unknown method 'magic'"):
        C.build([_seq(0, 1.5), _seq(1, 2.0)], "magic")
    with pytest.raises(C.ConstructionError, match="no sequences"):
        C.build([], "paper")
    with pytest.raises(C.ConstructionError, match="3 postures, at least 4"):
        C.build([_seq(0, 1.5, n=3), _seq(1, 2.0)], "paper")


def test_structured_free_radius_recalibrates_the_map():
    ds = make_dataset((1.5, 2.5, 3.5), sequences_per_radius=2, seed=5, n_range=(30, 32))
    cfg = C.StructuredConfig(tie_radius=False, lambda_constancy=10.0, max_iter=60)
    m = C.build(ds, "structured", cfg).manifold
    assert len(m.radius_knots_cm) in (2, 3)
    lo, hi = m.radius_range
    assert lo == pytest.approx(1.5, abs=0.3) and hi == pytest.approx(3.5, abs=0.3)


# --- a hold phase (the recorded squeeze-and-twist): why the order hint is uniform -----------
@pytest.fixture(scope="module")
def hold_dataset():
    return make_dataset(
        (1.5, 2.0, 2.5, 3.0), sequences_per_radius=2, seed=3, n_range=(30, 36), hold=(0.35, 0.6)
    )


def _monotonic(c):
    from shared.evaluation import monotonicity

    ok, _, _ = monotonicity(c.manifold)
    return sum(ok.values()), len(ok)


def test_structured_stays_monotonic_through_a_hold(hold_dataset):
    good, total = _monotonic(C.build(hold_dataset, "structured"))
    assert good == total
    # the one-sided hint lets the near-identical hold postures collapse out of order
    one_sided = C.StructuredConfig(order_kind="one_sided", lambda_order=1.0)
    good, total = _monotonic(C.build(hold_dataset, "structured", one_sided))
    assert good < total


def test_paper_keeps_time_order_through_a_hold(hold_dataset):
    good, total = _monotonic(C.build(hold_dataset, "paper"))
    assert good == total
    # unconstrained UKR training (the literal reading of Section IV) shuffles the hold
    unconstrained = C.PaperConfig(keep_order=False)
    good, total = _monotonic(C.build(hold_dataset, "paper", unconstrained))
    assert good < total


def test_paper_latent_time_stays_in_its_interval(hold_dataset):
    cfg = C.PaperConfig()
    c = C.build(hold_dataset, "paper", cfg)
    a, b = cfg.init_interval
    lo, hi = a - cfg.latent_margin * (b - a), b + cfg.latent_margin * (b - a)
    t = c.manifold.ukr.X_[:, TIME_DIM]
    assert np.all((t > lo) & (t < hi))
    # every radius spans (nearly) the whole interval: equal times mean equal phases
    radius = c.manifold.ukr.X_[:, RADIUS_DIM]
    for r in np.unique(radius):
        span = np.ptp(t[radius == r])
        assert span > 0.8 * (b - a), (r, span)
