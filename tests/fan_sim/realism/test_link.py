"""The lossy link: a Gilbert-Elliott channel gives its loss rate and its mean burst
length over many frames."""

from __future__ import annotations

import numpy as np
import pytest

from fan_sim.realism.link import FrameArrivals, GilbertElliott

N_FRAMES = 150_000


def runs_of_losses(lost: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive lost frames."""
    padded = np.concatenate([[0], lost.astype(int), [0]])
    edges = np.flatnonzero(np.diff(padded))
    return edges[1::2] - edges[::2]


@pytest.mark.parametrize("rate,burst", [(0.02, 2.0), (0.1, 5.0), (0.3, 1.5)])
def test_loss_rate_and_mean_burst(rate: float, burst: float) -> None:
    channel = GilbertElliott.from_rate(rate, burst, np.random.default_rng(7))
    assert channel.loss_rate == pytest.approx(rate)
    lost = np.array([channel.lost() for _ in range(N_FRAMES)])
    assert lost.mean() == pytest.approx(rate, rel=0.08)
    assert runs_of_losses(lost).mean() == pytest.approx(burst, rel=0.06)


@pytest.mark.parametrize("burst,after_loss", [(1.0, 0.0), (1 / 0.8, 0.2), (4.0, 0.75)])
def test_burst_length_sets_the_odds_of_a_second_loss(burst: float, after_loss: float) -> None:
    """After a lost frame the next is lost with probability 1 - 1 / burst: never for
    burst 1, as likely as any frame for 1 / (1 - rate) (independent losses)."""
    channel = GilbertElliott.from_rate(0.2, burst, np.random.default_rng(1))
    lost = np.array([channel.lost() for _ in range(N_FRAMES // 3)])
    assert lost[1:][lost[:-1]].mean() == pytest.approx(after_loss, abs=0.012)


def test_general_channel_rate() -> None:
    """Losses in both states (k, h): the long-run rate is (p h + r k) / (p + r)."""
    channel = GilbertElliott(p=0.05, r=0.25, k=0.01, h=0.6, rng=np.random.default_rng(2))
    expected = (0.05 * 0.6 + 0.25 * 0.01) / 0.3
    assert channel.loss_rate == pytest.approx(expected)
    lost = np.array([channel.lost() for _ in range(N_FRAMES)])
    assert lost.mean() == pytest.approx(expected, rel=0.05)


@pytest.mark.parametrize("kwargs,message", [
    ({"p": 1.2, "r": 0.5}, "p is a probability"), ({"p": 0.0, "r": 0.0}, "must move")])
def test_bad_channels_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        GilbertElliott(rng=np.random.default_rng(0), **kwargs)


def test_arrivals_keep_the_channel_order_and_seed() -> None:
    """A frame's fate depends on the seed and its index, not on which frames were asked."""
    def fates(order: list[int]) -> dict[int, bool]:
        arrivals = FrameArrivals(1 / 30, 0.0, GilbertElliott.from_rate(
            0.3, 2.0, np.random.default_rng(5)))
        return {k: arrivals.lost(k) for k in order}

    forward = fates(list(range(100)))
    assert fates([0, 99, *range(1, 99)]) == forward
    assert 10 < sum(forward.values()) < 50
