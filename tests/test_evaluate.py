"""Evaluation's fault rule (`evaluate.diverged`, the overlapped slots) and
`fault_bound` reaching both the training envs and the evaluations of a run."""
import jax
import jax.numpy as jnp
import numpy as np

from jbtd3 import evaluate as ev
from jbtd3 import resolve
from jbtd3.train import make_train

NAN = np.nan


def test_diverged_marks_non_finite_and_out_of_bound_steps():
    """Hand oracle: rewards [1, 2, 3, 2e4] with obs rows [0 0], [5e4 0], [nan 0],
    [0 0]: NaN where the obs is not finite; with bound 1e4 also where an obs entry
    (row 1) or the reward (row 3) is beyond it."""
    reward = jnp.array([1.0, 2.0, 3.0, 2e4])
    obs = jnp.array([[0.0, 0.0], [5e4, 0.0], [NAN, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(ev.diverged(reward, obs), [1.0, 2.0, NAN, 2e4])
    np.testing.assert_array_equal(ev.diverged(reward, obs, 1e4), [1.0, NAN, NAN, NAN])
    np.testing.assert_array_equal(ev.diverged(reward, -obs, 1e4), [1.0, NAN, NAN, NAN])
    np.testing.assert_array_equal(ev.diverged(reward, obs, 5e4), [1.0, 2.0, NAN, 2e4])


def test_slots_absorb_counts_an_out_of_bound_step_as_a_fault():
    """One slot of 2 episodes, one step: episode 0's obs entry 5e4 is beyond bound
    1e4, so its total becomes NaN; episode 1's reward adds as it came."""
    slots = ev.EvalSlots(actor=None, state=jnp.zeros((1, 2)), obs=jnp.zeros((1, 2, 2)),
                         t=jnp.zeros((1,), jnp.int32), alive=jnp.ones((1, 2), bool),
                         total=jnp.array([[1.0, 1.0]]))
    stepped = (jnp.zeros((2,)), jnp.array([[5e4, 0.0], [3.0, 0.0]]), jnp.array([2.0, 2.0]),
               jnp.zeros((2,)))
    np.testing.assert_array_equal(ev.slots_absorb(slots, stepped, 10, 1e4).total, [[NAN, 3.0]])
    np.testing.assert_array_equal(ev.slots_absorb(slots, stepped, 10).total, [[3.0, 3.0]])


def test_fault_bound_reaches_the_training_envs_and_the_evaluations():
    """The point env's obs are nowhere all within 1e-6: with fault_bound=1e-6 every
    training env step is a fault (counted, its episode ended, nothing stored from
    it but s' = s and reward 0) and every evaluation is NaN; at the default bound
    none is."""
    base = {"env": "point", "buffer_size": 5_000, "warmup_steps": 500, "eval_every": 1_000,
            "total_steps": 2_000}
    tight = resolve({**base, "fault_bound": 1e-6})
    _, out = jax.jit(make_train(tight).train)(jax.random.PRNGKey(0))
    assert int(np.sum(out["chunks"].train_faults)) == tight.eval_steps[-1]  # (all envs')
    assert np.all(np.isnan(out["eval_returns"]))
    assert np.all(out["chunks"].finite)  # rewards 0, s' = s: the learner stays finite
    _, out = jax.jit(make_train(resolve(base)).train)(jax.random.PRNGKey(0))
    assert int(np.sum(out["chunks"].train_faults)) == 0
    assert np.all(np.isfinite(out["eval_returns"]))


def test_fault_bound_reaches_the_greedy_envs_of_eq_5():
    """beta_pairs=greedy: the greedy envs' steps follow the same rule, so with
    fault_bound=1e-6 every row of their ring is a fault (reward 0, episode ended)."""
    cfg = resolve({"env": "point", "buffer_size": 5_000, "warmup_steps": 500,
                   "eval_every": 1_000, "total_steps": 2_000, "beta_pairs": "greedy",
                   "fault_bound": 1e-6})
    state, _ = jax.jit(make_train(cfg).train)(jax.random.PRNGKey(0))
    buf = state.probe.buffer
    rows = int(buf.rows)
    assert rows > 0
    np.testing.assert_array_equal(np.asarray(buf.data.reward)[:rows], 0.0)
    np.testing.assert_array_equal(np.asarray(buf.data.done)[:rows], 1.0)
