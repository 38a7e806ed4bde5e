"""Saved simulator states as starts: ``start_states`` / ``p_start_from_states`` and
:mod:`sb3_blocks.envs.snapshots`."""

import pickle

import numpy as np
import pytest

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.envs.snapshots import StartStates, get_state

THREE = dict(n_blocks=3, reward_type="Incremental", stack_only=True, max_blocks=3)


def run_and_save(path, steps=(15, 30), seed=3, **kwargs):
    """Run random actions from reset ``seed``, save the states after each of ``steps`` to
    ``path``; return the env and the observations at those steps."""
    env = FetchBlockConstructionEnv(**{**THREE, **kwargs})
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    saved, observations = [], []
    for t in range(1, max(steps) + 1):
        obs, *_ = env.step(rng.uniform(-1, 1, 4))
        if t in steps:
            saved.append(env.snapshot(seed, t))
            observations.append(obs)
    StartStates.concatenate(saved).save(path)
    return env, observations


def test_a_saved_state_is_restored_exactly(tmp_path):
    """The restored start has the saved step's simulator state bit for bit (qpos, qvel,
    mocap, fingers' targets), its goals and blocks; the observation differs only by the
    substep that the env step's positions lag behind (well under 2 mm)."""
    path = tmp_path / "states.npz"
    source, observations = run_and_save(path, steps=(30,))
    saved = StartStates.load(path)
    env = FetchBlockConstructionEnv(**THREE, start_states=str(path), p_start_from_states=1.0)
    obs, info = env.reset(seed=11)
    np.testing.assert_array_equal(get_state(env.model, env.data), saved.state[0])
    np.testing.assert_array_equal(env.data.qpos, source.data.qpos)
    np.testing.assert_array_equal(env.data.qvel, source.data.qvel)
    np.testing.assert_array_equal(env.data.mocap_pos, source.data.mocap_pos)
    np.testing.assert_array_equal(env.data.ctrl, source.data.ctrl)
    np.testing.assert_array_equal(obs["desired_goal"], observations[0]["desired_goal"])
    np.testing.assert_allclose(obs["achieved_goal"], observations[0]["achieved_goal"], atol=2e-3)
    np.testing.assert_allclose(obs["observation"], observations[0]["observation"], atol=2e-3)
    assert info["n_blocks"] == 3
    assert saved.seed.tolist() == [3] and saved.step.tolist() == [30]


def test_saved_starts_are_drawn_by_the_reset_seed_and_mixed_with_drawn_starts(tmp_path):
    path = tmp_path / "states.npz"
    run_and_save(path, steps=(10, 20, 30))
    saved = StartStates.load(path)
    env = FetchBlockConstructionEnv(**THREE, start_states=str(path), p_start_from_states=0.5)
    clone = FetchBlockConstructionEnv(**THREE, start_states=str(path), p_start_from_states=0.5)
    restored = 0
    for seed in range(40):
        a, _ = env.reset(seed=seed)
        b, _ = clone.reset(seed=seed)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])  # the same seed, the same start
        state = get_state(env.model, env.data)
        restored += any(np.array_equal(state, s) for s in saved.state)
    assert 8 <= restored <= 32, f"p_start_from_states 0.5 restored {restored} of 40 starts"


def test_at_zero_no_random_number_is_drawn(tmp_path):
    """A file given with p_start_from_states 0 changes no start: resets are the default's."""
    path = tmp_path / "states.npz"
    run_and_save(path)
    plain = FetchBlockConstructionEnv(**THREE, p_start_at_goal=0.5)
    with_file = FetchBlockConstructionEnv(**THREE, p_start_at_goal=0.5, start_states=str(path))
    for seed in range(5):
        a, _ = plain.reset(seed=seed)
        b, _ = with_file.reset(seed=seed)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_several_files_are_joined(tmp_path):
    first, second = tmp_path / "a.npz", tmp_path / "b.npz"
    run_and_save(first, steps=(10,), seed=1)
    run_and_save(second, steps=(10, 20), seed=2)
    env = FetchBlockConstructionEnv(**THREE, start_states=[str(first), str(second)], p_start_from_states=1.0)
    assert len(env.start_states) == 3
    assert env.start_states.seed.tolist() == [1, 2, 2]


def test_a_drawn_number_of_blocks_is_restored_with_its_padding(tmp_path):
    """States of a 2-block episode in a 2-to-3-block scene start 2-block episodes there."""
    path = tmp_path / "states.npz"
    source = FetchBlockConstructionEnv(n_blocks=(2, 3), n_blocks_weights=[1.0, 0.0], reward_type="Incremental")
    source.reset(seed=0)
    source.step(np.ones(4))
    assert source.n_active == 2
    source.snapshot().save(path)
    env = FetchBlockConstructionEnv(
        n_blocks=(2, 3), reward_type="Incremental", start_states=str(path), p_start_from_states=1
    )
    obs, info = env.reset(seed=5)
    assert info["n_blocks"] == 2
    np.testing.assert_array_equal(obs["block_mask"], [1.0, 1.0, 0.0])
    np.testing.assert_array_equal(env.data.qpos, source.data.qpos)


def test_pickling_keeps_the_states(tmp_path):
    path = tmp_path / "states.npz"
    run_and_save(path)
    env = FetchBlockConstructionEnv(**THREE, start_states=str(path), p_start_from_states=0.75)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.p_start_from_states == 0.75
    np.testing.assert_array_equal(clone.start_states.state, env.start_states.state)
    a, _ = env.reset(seed=4)
    b, _ = clone.reset(seed=4)
    np.testing.assert_array_equal(a["observation"], b["observation"])


def test_the_file_is_written_atomically_and_readable_by_others(tmp_path):
    path = tmp_path / "sub" / "states.npz"
    run_and_save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["states.npz"], "no temporary file is left behind"
    assert path.stat().st_mode & 0o044 == 0o044, "the file is readable by group and others"


def test_bad_input_is_a_one_line_error(tmp_path):
    path = tmp_path / "states.npz"
    run_and_save(path)
    with pytest.raises(ValueError, match="p_start_from_states > 0 needs start_states"):
        FetchBlockConstructionEnv(**THREE, p_start_from_states=0.5)
    with pytest.raises(ValueError, match="no file"):
        FetchBlockConstructionEnv(**THREE, start_states=str(tmp_path / "missing.npz"), p_start_from_states=0.5)
    with pytest.raises(ValueError, match="scene of 3 blocks .* this env's scene has 4"):
        FetchBlockConstructionEnv(n_blocks=4, max_blocks=4, start_states=str(path), p_start_from_states=0.5)
    one_block = tmp_path / "one_block.npz"
    source = FetchBlockConstructionEnv(n_blocks=(1, 3), n_blocks_weights=[1.0, 0.0, 0.0])
    source.reset(seed=0)
    source.snapshot().save(one_block)
    with pytest.raises(ValueError, match="episodes of 1..1 blocks; this env draws 2..3"):
        FetchBlockConstructionEnv(n_blocks=(2, 3), start_states=str(one_block), p_start_from_states=0.5)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="cannot read .* as an .npz file"):
        FetchBlockConstructionEnv(**THREE, start_states=str(junk), p_start_from_states=0.5)
    partial = tmp_path / "partial.npz"
    np.savez(partial, state=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="lacks goal, n_blocks"):
        FetchBlockConstructionEnv(**THREE, start_states=str(partial), p_start_from_states=0.5)
    short = tmp_path / "short.npz"
    np.savez(short, state=np.zeros((2, 350)), goal=np.zeros((2, 3, 3)), n_blocks=np.array([3]))
    with pytest.raises(ValueError, match="short.npz.*n_blocks must have 2 entries"):
        FetchBlockConstructionEnv(**THREE, start_states=str(short), p_start_from_states=0.5)
    with pytest.raises(ValueError, match="p_start_from_states"):
        FetchBlockConstructionEnv(**THREE, start_states=str(path), p_start_from_states=1.5)
