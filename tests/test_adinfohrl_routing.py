"""Routing each row through its own option's network: the tile layout by hand, its invariants
over many assignments, and the routed actor and the single critic against the dense forms they
replace, in value and gradient."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerances

from soc_jax import options
from soc_jax.algos.adinfohrl import routing
from soc_jax.algos.adinfohrl.networks import make_nets


def test_layout_by_hand():
    # Groups of sizes (2, 1, 3) in tiles of 2 take 1, 1 and 2 tiles: option 0 fills tile 0,
    # option 1 tile 1, option 2 tiles 2 and 3, each in the order its rows come.
    option = jnp.array([2, 0, 2, 1, 0, 2])
    slot, tile_option = routing.layout(option, num_options=3, tile=2)
    np.testing.assert_array_equal(slot, [4, 0, 5, 2, 1, 6])
    np.testing.assert_array_equal(tile_option, [0, 1, 2, 2])


@pytest.mark.parametrize("num_options, batch, tile", [(4, 40, 5), (3, 17, 4), (1, 9, 9), (4, 8, 1)])
def test_every_row_gets_its_own_slot_in_a_tile_of_its_option(num_options, batch, tile):
    rng = np.random.default_rng(batch)
    assignments = [rng.integers(0, num_options, batch) for _ in range(20)]
    assignments += [np.full(batch, num_options - 1), np.arange(batch) % num_options]
    capacity = routing.tile_count(batch, num_options, tile) * tile
    for option in assignments:
        slot, tile_option = routing.layout(jnp.asarray(option), num_options, tile)
        slot = np.asarray(slot)
        assert len(set(slot.tolist())) == batch
        assert slot.min() >= 0 and slot.max() < capacity
        np.testing.assert_array_equal(np.asarray(tile_option)[slot // tile], option)


def test_the_tile_count_is_the_worst_case():
    # Every group but one holds a single row: each starts a tile, so the count is reached.
    batch, num_options, tile = 10, 4, 3
    option = jnp.array([0, 1, 2] + [3] * 7)
    _, tile_option = routing.layout(option, num_options, tile)
    assert routing.tile_count(batch, num_options, tile) == 1 + 1 + 1 + 3 == tile_option.shape[0]


@pytest.fixture(scope="module")
def tiny_nets():
    nets = make_nets(3, 5, 2, (8, 6), 1e-3, 1e-3, 1e-3, 0.003)

    @jax.jit  # one program, not one per operation
    def init(key):
        params = nets.init(key)
        # Larger weights than the initialisation's, so that no output is near zero by accident.
        noise = jax.random.split(jax.random.fold_in(key, 1), len(jax.tree.leaves(params)))
        leaves = [
            p + 0.5 * jax.random.normal(k, p.shape)
            for p, k in zip(jax.tree.leaves(params), noise, strict=True)
        ]
        return jax.tree.unflatten(jax.tree.structure(params), leaves)

    params = init(jax.random.key(0))
    x = jax.random.normal(jax.random.key(2), (11, 5))
    option = jnp.array([0, 2, 2, 1, 0, 2, 2, 2, 1, 0, 2])
    return nets, params, x, option


@pytest.mark.parametrize("tile", [None, 1, 2, 11])
def test_routed_actions_and_their_gradient_are_the_dense_ones(tiny_nets, tile):
    # The same algebra in two layouts: compared in float64, where only a wrong gather or a
    # misrouted row, not the reassociated float32 sums, can move an entry.
    nets, params, x, option = tiny_nets
    with jax.enable_x64(True):
        actor, x64 = tolerances.float64((params.actor, x))

        def dense(actor):
            return options.active_row(nets.actor.apply(actor, x64), option)

        def routed(actor):
            return nets.assigned_actions(actor, x64, option, tile)

        def value_and_grad(f):  # jitted: one program each, not one per operation
            weights = jax.random.normal(jax.random.key(3), (11, 2), jnp.float64)
            return jax.jit(lambda a: (f(a), jax.grad(lambda b: jnp.sum(weights * f(b)))(a)))

        (a_dense, g_dense), (a_routed, g_routed) = (
            value_and_grad(f)(actor) for f in (dense, routed)
        )
        assert a_routed.dtype == jnp.float64
        np.testing.assert_allclose(a_routed, a_dense, **tolerances.FLOAT64)
        for d, r in zip(jax.tree.leaves(g_dense), jax.tree.leaves(g_routed), strict=True):
            np.testing.assert_allclose(r, d, **tolerances.FLOAT64)
    # Option 1's actor gets a gradient only from its own rows: drop them and it gets none.
    others = jnp.where(option == 1, 0, option)
    g_without = jax.jit(jax.grad(lambda a: jnp.sum(nets.assigned_actions(a, x, others, tile))))(
        params.actor
    )
    for leaf in jax.tree.leaves(g_without):
        assert np.all(np.asarray(leaf)[1] == 0)


def test_first_critic_is_the_twins_first(tiny_nets):
    nets, params, x, option = tiny_nets
    action = jnp.tanh(jax.random.normal(jax.random.key(4), (11, 2)))
    # Two programs: each value sums the layers' fan-ins, (5 + 2) + 8 + 6 terms.
    twins_first = nets.critic.apply(params.critic, x, action)[0]
    np.testing.assert_allclose(
        nets.first_critic(params.critic, x, action),
        twins_first,
        **tolerances.float32(21, twins_first),
    )
    # Per option, as the gating reads it: [B, K, A] actions give [B, K] values.
    mu = nets.actor.apply(params.actor, x)
    x_per_option = jnp.broadcast_to(x[:, None, :], mu.shape[:2] + x.shape[-1:])
    twins_first = nets.critic.apply(params.critic, x_per_option, mu)[0]
    np.testing.assert_allclose(
        nets.first_critic(params.critic, x_per_option, mu),
        twins_first,
        **tolerances.float32(21, twins_first),
    )
