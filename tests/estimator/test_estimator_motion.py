import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator import motion
from estimator.errors import MapError
from estimator.measurement import RandomWalk


def _oracle_matrix(free):
    n = free.shape[0]
    a = np.zeros((n * n, n * n))
    for iy in range(n):
        for ix in range(n):
            if not free[iy, ix]:
                continue
            moves = [
                (jy, jx)
                for jy in range(iy - 1, iy + 2)
                for jx in range(ix - 1, ix + 2)
                if 0 <= jy < n and 0 <= jx < n and free[jy, jx]
            ]
            for jy, jx in moves:
                a[jy * n + jx, iy * n + ix] = 1.0 / len(moves)
    return a


def test_hand_worked_3x3_with_obstacle():
    free = np.ones((3, 3), bool)
    free[1, 2] = False  # cell 5
    a = motion.transition_matrix(free).toarray()
    # corner cell 0 has neighbours 0, 1, 3, 4: 1/4 each
    assert_allclose(a[:, 0], [0.25, 0.25, 0, 0.25, 0.25, 0, 0, 0, 0])
    # centre cell 4: 8 free cells of 9 -> 1/8
    assert_allclose(a[:, 4], np.where(free.ravel(), 1 / 8, 0))
    # corner cell 2 next to the obstacle: 1, 2, 4 -> 1/3
    assert_allclose(a[:, 2], [0, 1 / 3, 1 / 3, 0, 1 / 3, 0, 0, 0, 0])
    assert np.all(a[5] == 0) and np.all(a[:, 5] == 0)


def test_loop_oracle_random_masks():
    rng = np.random.default_rng(4)
    for n in (2, 4, 7):
        free = rng.random((n, n)) < 0.7
        assert_allclose(motion.transition_matrix(free).toarray(), _oracle_matrix(free), atol=1e-15)


def test_mass_conserved_and_obstacles_stay_zero():
    rng = np.random.default_rng(8)
    free = rng.random((12, 12)) < 0.75
    a = motion.transition_matrix(free)
    p = rng.random(144) * free.ravel()
    p /= p.sum()
    q = motion.apply(a, p, steps=25)
    assert_allclose(q.sum(), 1.0, atol=1e-12)
    assert np.all(q[~free.ravel()] == 0) and np.all(q >= 0)
    batch = np.stack([p, p[::-1] * free.ravel() / (p[::-1] * free.ravel()).sum()])
    qb = motion.apply(a, batch, steps=3)
    assert_allclose(qb[0], motion.apply(a, p, steps=3), atol=1e-15)
    assert_allclose(qb.sum(axis=1), 1.0, atol=1e-12)
    assert_allclose(batch[0], p)  # input untouched


def test_steps_between_carries_remainder():
    # period 5 m / 2 m/s = 2.5 s; steps at 2.5, 5.0, 7.5, ...
    assert motion.steps_between(0.0, 2.4, dx_m=5, speed_max_m_s=2) == 0
    assert motion.steps_between(0.0, 2.5, dx_m=5, speed_max_m_s=2) == 1
    edges = np.linspace(0.0, 30.0, 41)  # 0.75 s apart, never a multiple boundary issue
    per = [motion.steps_between(a, b, dx_m=5, speed_max_m_s=2) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    assert sum(per) == motion.steps_between(0.0, 30.0, dx_m=5, speed_max_m_s=2) == 12
    at = motion.steps_at(edges, dx_m=5, speed_max_m_s=2)
    assert at[0] == 0 and at[1:].tolist() == per


@pytest.mark.parametrize(
    "kwargs, words",
    [(dict(dx_m=0.0, speed_max_m_s=1.0), "dx_m"), (dict(dx_m=1.0, speed_max_m_s=-1.0), "speed_max_m_s")],
)
def test_step_period_rejects(kwargs, words):
    with pytest.raises(MapError, match=words):
        motion.step_period_s(**kwargs)


def test_bad_mask():
    with pytest.raises(MapError, match="square bool"):
        motion.transition_matrix(np.ones((3, 4), bool))


def test_random_walk_matches_operator_column():
    free = np.ones((5, 5), bool)
    free[2, 3] = False
    a = motion.transition_matrix(free).toarray()
    rng = np.random.default_rng(21)
    start = 2 * 5 + 2  # centre, next to the obstacle: 8 moves
    draws = 80_000
    cells = RandomWalk(free).step(np.full(draws, start), rng)
    freq = np.bincount(cells, minlength=25) / draws
    expected = a[:, start]
    sigma = np.sqrt(expected * (1 - expected) / draws)
    assert np.all(np.abs(freq - expected) <= 5 * sigma + 1e-12)
    assert freq[13] == 0.0
    # two steps: distribution A^2 e_start
    cells2 = RandomWalk(free).step(np.full(draws, start), rng, steps=2)
    freq2 = np.bincount(cells2, minlength=25) / draws
    exp2 = (a @ a)[:, start]
    assert np.all(np.abs(freq2 - exp2) <= 5 * np.sqrt(exp2 * (1 - exp2) / draws) + 1e-12)


def test_hand_worked_4x4_two_steps():
    free = np.ones((4, 4), bool)
    a = motion.transition_matrix(free)
    p = np.zeros(16)
    p[0] = 1.0
    one = motion.apply(a, p)
    assert_allclose(one[[0, 1, 4, 5]], 0.25)
    two = motion.apply(a, p, steps=2)
    # cell 0 gets 1/4 of cell 0, 1/6 of cells 1 and 4 (edge cells: 6 moves), 1/9 of cell 5
    assert_allclose(two[0], 0.25 / 4 + 0.25 / 6 + 0.25 / 6 + 0.25 / 9, rtol=1e-14)
    assert_allclose(two[0], 25 / 144, rtol=1e-14)
    # cell 10 (iy 2, ix 2) is reached only from cell 5: 1/4 * 1/9
    assert_allclose(two[10], 1 / 36, rtol=1e-14)
    assert_allclose(two.sum(), 1.0, atol=1e-15)
