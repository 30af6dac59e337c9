"""Decomposition, migration and ghosts on any number of ranks."""
import numpy as np
import pytest
from mpi4py import MPI

from fpm_petsc.kernels import reference
from fpm_petsc.seeding import index_share
from fpm_petsc.parallel import (RCB, Halo, global_counts, global_max, global_min, global_sum,
                                migrate, needs_rebalance, previous_rows)

from clouds import distributed_random_cloud, random_points

pytestmark = pytest.mark.parallel


def _each_id_once(comm, ids, n):
    """True on all ranks when the ids over all ranks are exactly 0 .. n-1, each once (checked
    by sending each id to rank id % size, so that no rank gathers all of them)."""
    dest = ids % comm.size
    got = migrate(comm, dest, {"ids": ids})["ids"]
    mine = np.arange(comm.rank, n, comm.size)
    ok = len(got) == len(mine) and np.array_equal(np.sort(got), mine)
    return comm.allreduce(ok, op=MPI.LAND)


def test_rcb_balances_the_load(comm):
    cloud, rcb = distributed_random_cloud(comm, 5000)
    loads = comm.allgather(len(cloud.ids))
    assert max(loads) - min(loads) <= 2
    assert not needs_rebalance(comm, len(cloud.ids))
    assert comm.allreduce(bool(np.all(rcb.owner(cloud.x) == comm.rank)), op=MPI.LAND)


def test_rcb_balances_weighted_load(comm):
    """Particles weighing 0.1 (those of the unit square's left fifth, as a wall's weigh against
    the fluid's) make the boxes balance the summed weights, not the counts."""
    cloud, _ = distributed_random_cloud(comm, 6000)
    weights = np.where(cloud.x[:, 0] < 0.2, 0.1, 1.0)
    rcb = RCB.build(comm, cloud.x, weights)
    moved = migrate(comm, rcb.owner(cloud.x), {"x": cloud.x, "w": weights})
    loads = comm.allgather(float(moved["w"].sum()))
    counts = comm.allgather(len(moved["w"]))
    assert max(loads) - min(loads) <= 2.0  # a cut falls between two particles
    assert not needs_rebalance(comm, moved["w"].sum())
    if comm.size > 1:  # the light particles' boxes hold more of them
        assert max(counts) > 1.1 * min(counts)
        assert needs_rebalance(comm, len(moved["w"]))


def test_migration_loses_and_duplicates_no_particle(comm):
    n = 3000
    cloud, rcb = distributed_random_cloud(comm, n)
    x, ids = cloud.x, cloud.ids
    payload = np.stack([ids * 2.0, -ids * 1.0], axis=1)  # travels with its particle
    rng = np.random.default_rng(11 + comm.rank)
    for move in range(25):
        x = x + rng.normal(scale=0.05, size=x.shape)
        if move % 5 == 4:  # rebalance now and then, as a run does when the load drifts
            rcb = RCB.build(comm, x)
        moved = migrate(comm, rcb.owner(x), {"x": x, "ids": ids, "payload": payload})
        x, ids, payload = moved["x"], moved["ids"], moved["payload"]
        assert comm.allreduce(bool(np.all(rcb.owner(x) == comm.rank)), op=MPI.LAND)
        assert global_sum(comm, len(ids)) == n
        assert comm.allreduce(bool(np.array_equal(payload[:, 0], ids * 2.0)), op=MPI.LAND)
    assert _each_id_once(comm, ids, n)


def test_ghosts_are_exactly_the_particles_within_h(comm):
    n, h = 1500, 0.07
    cloud, rcb = distributed_random_cloud(comm, n)
    halo = Halo.build(comm, rcb, cloud.x, cloud.ids, h)
    # The test (not the program) knows the whole cloud, to find the expected ghosts by brute force.
    everything = random_points(n, 3)
    others = np.setdiff1d(np.arange(n), cloud.ids)
    ptr, idx = reference.neighbours_of(cloud.x, everything[others], h)
    expected = others[np.diff(ptr) > 0]
    ok = np.array_equal(np.sort(halo.ghost_ids), expected)
    ok &= len(np.unique(halo.ghost_ids)) == halo.n_ghost
    ok &= np.allclose(halo.ghost_x, everything[halo.ghost_ids])
    # Exchanging a field delivers each ghost its owner's value; global numbers are consistent.
    ok &= np.array_equal(halo.exchange(cloud.ids * 10), halo.ghost_ids * 10)
    vector = np.stack([cloud.x[:, 1], cloud.ids.astype(float)], axis=1)
    ok &= np.array_equal(halo.exchange(vector), np.stack([halo.ghost_x[:, 1],
                                                          halo.ghost_ids.astype(float)], axis=1))
    owner_global = migrate(comm, halo.ghost_rank, {"g": halo.ghost_global, "i": halo.ghost_index})
    ok &= np.array_equal(owner_global["g"] - halo.offset, owner_global["i"])
    assert comm.allreduce(bool(ok), op=MPI.LAND)
    assert global_sum(comm, halo.n_ghost) > 0 or comm.size == 1
    if comm.size >= 3:  # some rank's ghosts come from a rank beyond its sibling in the tree
        assert comm.allreduce(bool(set(halo.ghost_rank.tolist()) - _siblings(rcb, comm.rank)),
                              op=MPI.LOR)
    halo.destroy()


def _siblings(rcb, rank):
    """The ranks under the parent of `rank`'s leaf in the RCB tree, `rank` itself excluded."""
    leaf = int(np.flatnonzero((rcb.left < 0) & (rcb.lo == rank))[0])
    parent = int(np.flatnonzero((rcb.left == leaf) | (rcb.right == leaf))[0])
    return set(range(rcb.lo[parent], rcb.hi[parent])) - {rank}


def test_reductions_on_a_rank_without_particles(comm):
    values = np.arange(5.0) if comm.rank == 0 else np.zeros(0)
    assert global_max(comm, values) == 4.0
    assert global_min(comm, values) == 0.0
    assert global_sum(comm, values.sum()) == 10.0
    assert global_max(comm, np.zeros(0), empty=-1.0) == -1.0
    assert global_counts(comm, [values > 1.5, 2, np.zeros(0, dtype=bool)]) == [3, 2 * comm.size, 0]


def test_share_covers_every_index_once(comm):
    parts = [index_share(101, r, 3) for r in range(3)]
    assert np.array_equal(np.concatenate(parts), np.arange(101))


def test_previous_rows_finds_every_id_where_it_was(comm):
    """Ids that stayed, moved rank, were removed or are new: each gets its row in the earlier
    numbering (-1 for a new one), the same as a look-up in the whole earlier list."""
    ids = np.random.default_rng(5).permutation(300)
    then_rank = (ids * 7 + 3) % comm.size
    held_then = [ids[then_rank == r] for r in range(comm.size)]  # rank order, then list order
    row_of = {int(i): k for k, i in enumerate(np.concatenate(held_then))}
    offset = sum(len(h) for h in held_then[:comm.rank])
    now = np.concatenate([ids[ids % 10 != 0], 1000 + np.arange(20)])  # 30 removed, 20 new
    stay = np.random.default_rng(6).random(len(now)) < 0.8
    now_rank = np.where(stay & (now < 1000), (now * 7 + 3) % comm.size, (now * 5 + 1) % comm.size)
    mine = now[now_rank == comm.rank][::-1]
    rows = previous_rows(comm, held_then[comm.rank], offset, mine)
    expected = np.array([row_of.get(int(i), -1) for i in mine], dtype=np.int64)
    assert comm.allreduce(bool(np.array_equal(rows, expected)), op=MPI.LAND)


def test_migrated_particles_come_by_source_rank_then_in_their_order_there(comm):
    rng = np.random.default_rng(comm.rank)
    n = 200 + 37 * comm.rank
    ids = comm.rank * 10_000 + np.arange(n)  # increasing with the source rank and the order
    destination = rng.integers(0, comm.size, n)
    arrays = {"ids": ids, "x": np.column_stack([ids, -ids]).astype(float),
              "flag": ids % 3 == 0}
    out = migrate(comm, destination, arrays)
    assert np.all(np.diff(out["ids"]) > 0)
    assert np.array_equal(out["x"], np.column_stack([out["ids"], -out["ids"]]))
    assert out["flag"].dtype == bool and np.array_equal(out["flag"], out["ids"] % 3 == 0)
    kept = ids[destination == comm.rank]
    assert np.array_equal(np.intersect1d(out["ids"], ids), kept)
    assert global_sum(comm, len(out["ids"])) == global_sum(comm, n)


def test_neighbour_ranks_name_each_other(comm):
    """A pair of ranks finds each other or neither (a send without its receive would hang the
    halo's and management's exchanges): 64 boxes cut at awkward coordinates in a periodic box,
    at distances equal to the gaps themselves (local: the boxes are given)."""
    from fpm_petsc.domain import Domain

    class Boxes:
        dim, size = 2, 64
        edges = np.cumsum(np.full(8, 0.1 + 0.2 / 3)) * 0.7  # cut points that do not add up
        lo, hi = np.concatenate([[0.0], edges[:-1]]), edges

        def boxes(self, domain=None):
            i, j = np.divmod(np.arange(self.size), 8)
            return np.stack([np.stack([self.lo[i], self.lo[j]], 1),
                             np.stack([self.hi[i], self.hi[j]], 1)], axis=1)

        neighbour_ranks = RCB.neighbour_ranks

    domain = Domain(periodic=(True, True), lo=(0.0, 0.0), hi=(Boxes.edges[-1],) * 2)
    boxes, shifts = Boxes(), domain.shifts()
    for h in (0.0, Boxes.edges[0], Boxes.edges[1] - Boxes.edges[0], 0.25):
        peers = {r: set(boxes.neighbour_ranks(r, h, shifts, domain).tolist())
                 for r in range(Boxes.size)}
        assert all((q in peers[r]) == (r in peers[q]) for r in peers for q in peers), h
    assert len(peers[0]) > 8  # the last distance reaches past the next boxes
