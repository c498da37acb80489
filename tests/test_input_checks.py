"""Bad values are a ValueError naming the field, before anything runs (checks shared by the library)."""

import dataclasses
import math

import pytest

from pushsort_jax import evaluate
from pushsort_jax import episode as E
from pushsort_jax import scene as S
from pushsort_jax.pytree import check_positive, pad_batch
from pushsort_jax.training import presets


@dataclasses.dataclass(frozen=True)
class Fields:
    count: object = 3
    rate: object = 0.1


@pytest.mark.parametrize("value", [0, -1, math.inf, math.nan, "3", True, None])
def test_a_rate_must_be_a_positive_finite_number(value):
    with pytest.raises(ValueError, match=r"^rate: must be a positive finite number"):
        check_positive(Fields(rate=value), "rate")


@pytest.mark.parametrize("value", [0, 2.5, math.inf, "3", True])
def test_a_count_must_be_a_positive_int(value):
    with pytest.raises(ValueError, match=r"^count: must be a positive int"):
        check_positive(Fields(count=value), "count", integer=True)
    check_positive(Fields(), "count", integer=True)
    check_positive(Fields(), "rate")


def test_pad_batch_fills_with_the_last_item_and_names_a_short_width():
    assert pad_batch([4, 5], 4) == [4, 5, 5, 5]
    assert pad_batch([4, 5], 2) == [4, 5]
    for items, width in (([1, 2, 3], 2), ([], 1)):
        with pytest.raises(ValueError, match=r"^width: must be at least"):
            pad_batch(items, width)


def test_training_epochs_must_be_a_whole_number():
    from pushsort_jax.training.autoencoder import train_autoencoder

    config = dataclasses.replace(presets.PRESETS["tiny"].autoencoder, epochs=2.5)
    with pytest.raises(ValueError, match=r"^epochs: must be a positive int"):
        train_autoencoder(config, "/nonexistent/never-written")


def test_run_batch_refuses_a_seed_given_twice():
    """Scenes are keyed by seed: a repeat would silently run the last scene twice."""
    dist = S.SceneDistribution(num_objects=4, num_classes=2)
    a, b = S.sample_scene(dist, seed=0), S.sample_scene(dist, seed=1)
    with pytest.raises(ValueError, match=r"^seeds: each scene needs its own seed, got \[0\]"):
        evaluate.run_batch([a, b], E.PlannerConfig(), seeds=[0, 0], engine="mujoco")
