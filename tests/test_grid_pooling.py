"""Trajnet++ grid pooling: where neighbours land, what they write, and batch-wide vectorisation."""

import pytest
import torch

from socialpose_plugin_lstm.grid_pooling import GridPooling


def _scene(positions, velocities, present=None):
    pos = torch.tensor([positions], dtype=torch.float32)
    vel = torch.tensor([velocities], dtype=torch.float32)
    present = torch.ones(pos.shape[:2], dtype=torch.bool) if present is None else torch.tensor([present])
    return pos, vel, present


def _directional(**kwargs):
    return GridPooling("directional", hidden=4, d_pose=0, out_dim=8, n=12, cell_side=0.6, **kwargs)


def test_neighbour_0_7_m_to_the_right_lands_one_cell_right_of_centre():
    pool = _directional()
    pos, vel, present = _scene([[0.0, 0.0], [0.7, 0.0]], [[0.1, 0.0], [0.3, 0.2]])
    grid = pool.grid(torch.zeros(1, 2, 4), pos, vel, present)  # [1, 2, C, n, n]
    # 0.7 / 0.6 + 6 = 7.17 -> cell x 7; y 0 / 0.6 + 6 -> cell y 6 (the grid's centre is cell (6, 6))
    expected = torch.zeros(2, 12, 12)
    expected[:, 7, 6] = torch.tensor([0.2, 0.2])
    torch.testing.assert_close(grid[0, 0], expected)
    # and the agent is 0.7 m to the left of its neighbour: -1.17 + 6 = 4.83 -> cell x 4
    expected = torch.zeros(2, 12, 12)
    expected[:, 4, 6] = torch.tensor([-0.2, -0.2])
    torch.testing.assert_close(grid[0, 1], expected)


def test_out_of_grid_neighbours_and_absent_agents_are_ignored():
    pool = _directional()
    pos, vel, present = _scene(
        [[0.0, 0.0], [3.7, 0.0], [0.0, -3.5], [0.7, 0.0], [0.0, 0.0]],
        [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [5.0, 5.0], [7.0, 7.0]],
        present=[True, True, True, False, False],
    )
    grid = pool.grid(torch.zeros(1, 5, 4), pos, vel, present)[0, 0]
    # 3.7 m is past the grid's half-width 3.6 m; -3.5 m is inside its lowest row (cell 0)
    assert grid.abs().sum() == pytest.approx(1.0)
    assert grid[1, 6, 0] == pytest.approx(1.0)
    # absent agents neither pool nor are pooled
    assert pool.grid(torch.zeros(1, 5, 4), pos, vel, present)[0, 3:].abs().sum() == 0


def test_neighbours_in_one_cell_add_up():
    pool = _directional()
    pos, vel, present = _scene([[0.0, 0.0], [0.7, 0.1], [0.8, 0.2]], [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])
    grid = pool.grid(torch.zeros(1, 3, 4), pos, vel, present)[0, 0]
    assert grid[0, 7, 6] == pytest.approx(0.3)


def test_social_grid_holds_the_neighbours_compressed_hidden_state():
    pool = GridPooling("social", hidden=6, d_pose=0, out_dim=8, latent=3)
    pos, vel, present = _scene([[0.0, 0.0], [0.0, 0.7]], [[0.0, 0.0], [0.0, 0.0]])
    states = torch.randn(1, 2, 6)
    grid = pool.grid(states, pos, vel, present)[0, 0]
    with torch.no_grad():
        torch.testing.assert_close(grid[:, 6, 7], pool.hidden_dim_encoding(states[0, 1]))
    assert pool.channels == 3 and grid.abs().sum(0).nonzero().tolist() == [[6, 7]]


def test_dir_social_grid_holds_relative_velocity_then_hidden_state():
    pool = GridPooling("dir_social", hidden=6, d_pose=0, out_dim=8, latent=3)
    assert pool.channels == 5
    pos, vel, present = _scene([[0.0, 0.0], [-0.7, 0.0]], [[0.1, 0.1], [0.0, 0.3]])
    states = torch.randn(1, 2, 6)
    cell = pool.grid(states, pos, vel, present)[0, 0, :, 4, 6]
    with torch.no_grad():
        torch.testing.assert_close(cell, torch.cat([torch.tensor([-0.1, 0.2]), pool.hidden_dim_encoding(states[0, 1])]))


def test_directional_pooling_reads_velocities_relative_to_the_agents():
    torch.manual_seed(0)
    pool = _directional()
    pos = torch.randn(2, 5, 2)
    vel = torch.randn(2, 5, 2) * 0.3
    present = torch.ones(2, 5, dtype=torch.bool)
    states = torch.zeros(2, 5, 4)
    out = pool(states, pos, vel, present)
    # the same velocity added to every agent changes no relative velocity
    torch.testing.assert_close(pool(states, pos, vel + torch.tensor([0.4, -0.2]), present), out)
    # one agent's own velocity does change what its neighbours see
    faster = vel.clone()
    faster[0, 1] += 0.5
    assert not torch.allclose(pool(states, pos, faster, present), out)


def test_pose_joins_the_grid_and_the_agents_own_pose_reaches_its_pooling():
    pool = GridPooling("directional", hidden=4, d_pose=3, out_dim=8, latent=2)
    assert pool.channels == 4  # relative velocity + the neighbour's compressed pose
    pos, vel, _ = _scene([[0.0, 0.0], [0.7, 0.0]], [[0.0, 0.0], [0.0, 0.0]])
    alone = torch.tensor([[True, False]])
    states = torch.randn(1, 2, 7)
    other = states.clone()
    other[0, 0, 4:] += 1.0  # only the agent's own pose changes; no neighbour is present
    assert not torch.allclose(pool(states, pos, vel, alone)[0, 0], pool(other, pos, vel, alone)[0, 0])
    no_own = GridPooling("directional", hidden=4, d_pose=3, out_dim=8, latent=2, own_pose=False)
    torch.testing.assert_close(no_own(states, pos, vel, alone)[0, 0], no_own(other, pos, vel, alone)[0, 0])


@pytest.mark.parametrize("kind", ["social", "directional", "dir_social"])
def test_batch_of_scenes_equals_each_scene_alone(kind):
    torch.manual_seed(1)
    pool = GridPooling(kind, hidden=6, d_pose=2, out_dim=8, latent=3, n=8, cell_side=0.6)
    sizes = [4, 1, 3]
    b, n = len(sizes), max(sizes)
    pos = torch.randn(b, n, 2) * 1.5
    vel = torch.randn(b, n, 2) * 0.3
    states = torch.randn(b, n, 8)
    present = torch.zeros(b, n, dtype=torch.bool)
    for i, size in enumerate(sizes):
        present[i, :size] = True
    present[0, 2] = False  # an agent absent at this step
    out = pool(states, pos, vel, present)
    for i, size in enumerate(sizes):
        alone = pool(states[i:i + 1, :size], pos[i:i + 1, :size], vel[i:i + 1, :size], present[i:i + 1, :size])
        torch.testing.assert_close(out[i:i + 1, :size], alone)
    # padding rows hold garbage that no real agent sees: changing it changes nothing real
    pos2 = pos.clone()
    pos2[1, 1:] = 0.1
    torch.testing.assert_close(pool(states, pos2, vel, present)[present], out[present])


def test_trajnetpp_reference_embedding_is_two_layers_1024_to_256():
    pool = GridPooling("social", hidden=128, d_pose=0, out_dim=256, n=16, latent=16,
                       embedding_arch="two_layer", layer_dim=1024)
    shapes = [tuple(m.weight.shape) for m in pool.embedding if isinstance(m, torch.nn.Linear)]
    assert shapes == [(1024, 16 * 16 * 16), (256, 1024)]
    with pytest.raises(ValueError, match="embedding_arch"):
        GridPooling("social", hidden=4, d_pose=0, out_dim=8, embedding_arch="three_layer")
    with pytest.raises(ValueError, match="kind"):
        GridPooling("occupancy", hidden=4, d_pose=0, out_dim=8)


@pytest.mark.parametrize("kind", ["social", "directional", "dir_social"])
@pytest.mark.parametrize("d_pose", [0, 3])
def test_sparse_path_equals_the_dense_grid_in_values_and_gradients(kind, d_pose, monkeypatch):
    torch.manual_seed(2)
    pool = GridPooling(kind, hidden=5, d_pose=d_pose, out_dim=7, latent=4, n=6, cell_side=0.6)
    b, n = 3, 9
    pos = torch.randn(b, n, 2) * 2.0  # some neighbours inside the 3.6 m grid, some outside
    vel = torch.randn(b, n, 2) * 0.3
    states = torch.randn(b, n, 5 + d_pose, requires_grad=True)
    present = torch.rand(b, n) > 0.25
    present[2] = False  # a scene with nobody present
    results = []
    for sparse in (False, True):
        monkeypatch.setattr(GridPooling, "sparse", sparse)
        states.grad = None
        pool.zero_grad()
        out = pool(states, pos, vel, present)
        (out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
        state_grad = torch.zeros_like(states) if states.grad is None else states.grad.clone()  # directional, no pose
        results.append((out.detach(), state_grad, pool.embedding[0].weight.grad.clone()))
    for dense, sparse in zip(*results):
        torch.testing.assert_close(sparse, dense, rtol=1e-5, atol=1e-6)
    assert results[0][2].abs().sum() > 0


def test_sparse_recurrence_shares_one_table_and_matches_dense_across_optimiser_steps(monkeypatch):
    """The steps of a recurrence share one transposed copy of the weight until the optimiser moves
    it; gradients through the shared copy (several steps, two backward passes, two updates) are the
    dense path's."""
    torch.manual_seed(3)
    b, n, steps = 2, 7, 3
    pos = [torch.randn(b, n, 2) * 1.5 for _ in range(steps)]
    vel = [torch.randn(b, n, 2) * 0.3 for _ in range(steps)]
    states0 = torch.randn(b, n, 5 + 3)
    present = torch.rand(b, n) > 0.2
    runs = {}
    for sparse in (False, True):
        monkeypatch.setattr(GridPooling, "sparse", sparse)
        torch.manual_seed(4)
        pool = GridPooling("social", hidden=5, d_pose=3, out_dim=8, latent=4, n=6, cell_side=0.6)
        grads, tables = [], []
        for update in range(2):
            for _ in range(2):  # two forward/backward passes before the update: the gradients add up
                states = states0
                for t in range(steps):
                    out = pool(states, pos[t], vel[t], present)
                    states = torch.cat([out[..., :5].tanh(), states0[..., 5:]], dim=-1)
                    if sparse:
                        tables.append(pool._weights(pool.embedding[0].weight, 6 * 6 * pool.channels)[0])
                (out ** 2).sum().backward()
            grads.append(pool.embedding[0].weight.grad.clone())
            with torch.no_grad():  # an SGD step in place (torch.optim's first one imports torch._dynamo, seconds)
                for p in pool.parameters():
                    p -= 0.1 * p.grad
                    p.grad = None
        runs[sparse] = grads
        if sparse:
            per_update = 2 * steps
            assert all(t is tables[0] for t in tables[:per_update])
            assert tables[per_update] is not tables[0]  # the update moved the weight: a new copy
    for dense, sparse in zip(runs[False], runs[True]):
        torch.testing.assert_close(sparse, dense, rtol=1e-5, atol=1e-6)


def test_a_pooling_that_has_trained_can_be_deep_copied():
    import copy

    pool = GridPooling("social", hidden=5, d_pose=3, out_dim=8, latent=4, n=6, cell_side=0.6)
    states = torch.randn(2, 4, 8)
    pos, vel, present = torch.randn(2, 4, 2), torch.randn(2, 4, 2), torch.ones(2, 4, dtype=torch.bool)
    pool(states, pos, vel, present).sum()  # caches a graph-attached table
    twin = copy.deepcopy(pool)
    with torch.no_grad():
        torch.testing.assert_close(twin(states, pos, vel, present), pool(states, pos, vel, present))


@pytest.mark.parametrize("kind", ["directional", "dir_social"])
@pytest.mark.parametrize("sparse", [True, False])
def test_the_first_agents_grids_alone_are_those_of_every_agents_pooling(kind, sparse, monkeypatch):
    monkeypatch.setattr(GridPooling, "sparse", sparse)
    torch.manual_seed(0)
    pool = GridPooling(kind, hidden=4, d_pose=3, out_dim=8, n=6, cell_side=0.6, latent=2)
    pos, vel = torch.rand(3, 5, 2) * 2.0, torch.randn(3, 5, 2) * 0.3
    present = torch.rand(3, 5) > 0.2
    states = torch.randn(3, 5, 7)
    every = pool(states, pos, vel, present)
    torch.testing.assert_close(pool(states, pos, vel, present, queries=2), every[:, :2])
    torch.testing.assert_close(pool(states, pos, vel, present, queries=1), every[:, :1])


@pytest.mark.parametrize("kind", ["social", "directional", "dir_social"])
@pytest.mark.parametrize("d_pose", [0, 3])
def test_grids_without_neighbours_skip_the_embedding_bag_and_train_as_the_dense_path(kind, d_pose, monkeypatch):
    """One walker a scene (Bandai): nobody is in any grid. The sparse path then never calls
    embedding_bag, yet Adam with weight decay moves every parameter as on the dense path, including
    the ones no grid reached (their gradient is zero, not absent)."""
    from socialpose_core.engine.optim import Adam
    from socialpose_plugin_lstm import grid_pooling

    b, steps, hidden = 4, 3, 5
    pos = [torch.randn(b, 1, 2) for _ in range(steps)]
    vel = [torch.randn(b, 1, 2) * 0.3 for _ in range(steps)]
    states0 = torch.randn(b, 1, hidden + d_pose)
    present = torch.ones(b, 1, dtype=torch.bool)
    bag = grid_pooling.F.embedding_bag
    params = {}
    for sparse in (False, True):
        monkeypatch.setattr(GridPooling, "sparse", sparse)
        calls = []
        monkeypatch.setattr(grid_pooling.F, "embedding_bag", lambda *a, **k: calls.append(1) or bag(*a, **k))
        torch.manual_seed(5)
        pool = GridPooling(kind, hidden=hidden, d_pose=d_pose, out_dim=8, latent=4, n=6, cell_side=0.6)
        optimiser = Adam(pool.parameters(), lr=1e-2, weight_decay=1e-2)
        for _ in range(3):
            states, loss = states0, 0.0
            for t in range(steps):
                out = pool(states, pos[t], vel[t], present)
                states = torch.cat([out[..., :hidden].tanh(), states0[..., hidden:]], dim=-1)
                loss = loss + (out ** 2).sum()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
        assert not calls
        params[sparse] = {name: p.detach().clone() for name, p in pool.named_parameters()}
    for name, dense in params[False].items():
        torch.testing.assert_close(params[True][name], dense, rtol=1e-6, atol=1e-7, msg=name)
