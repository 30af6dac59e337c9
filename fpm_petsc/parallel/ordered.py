"""Choices in one global order made with the neighbouring ranks only (particle management's
fills and merges; docs/design-notes.md, "Management decided with the neighbours only").

The greedy rule "take each candidate, in the global order, unless an earlier conflicting one
was taken" gives one answer whatever the ranks. A candidate's fate hangs only on the earlier
candidates it conflicts with, and those lie within a known distance, so each rank needs only
those of the ranks around it (`peers`) that lie near its box: it decides its own in rounds,
each as soon as every earlier one it conflicts with is decided, and tells its peers, until no
rank has one undecided (the earliest undecided candidate of all is decided in every round, so
the rounds end). The positions of the chosen ones in the global order (the new particles' ids)
come from home ranks that each sort one stretch of the order, with an exclusive scan of their
counts. A rank sees its own candidates and its peers' near its box, and as a home its stretch
of the chosen ones' order (the homes cut the primary key's range evenly, not the items: the
fills' gaps crowd above their lower bound, so one home can take a large share of them, all of
them small lists).
"""
import numpy as np

from .decomposition import migrate
from .halo import exchange_with_peers
from .reductions import global_any, owned_offset

UNDECIDED, TAKEN, PASSED = 0, 1, -1


def peer_candidates(comm, peers, own, wanted):
    """{peer: (its candidates near this rank's box, their indices there)} (collective among
    peers: `peers` must be symmetric, as the decomposition's neighbour_ranks are). own: a tuple
    of row-aligned arrays, this rank's candidates; wanted[q]: the indices of those that peer q
    may need (the ones near its box), sent to it."""
    return exchange_with_peers(comm, peers, {q: (tuple(a[wanted[q]] for a in own), wanted[q])
                                             for q in peers})


def decide_in_order(comm, sequence, earlier, blocked, sent, received):
    """The statuses (TAKEN or PASSED) of the known candidates: this rank's own first, then its
    peers' (collective).

    sequence: the own candidates (their indices) in the global order; earlier[k]: the indices
    among the known candidates of those that come before own candidate k in the order and
    conflict with it; blocked: own candidates passed over whatever comes before them; sent[q]:
    the own candidates sent to peer q; received[q]: the indices among the known candidates of
    those peer q sent, in its order. Each round a peer gets the statuses of what it was sent."""
    n_own = len(blocked)
    n_known = n_own + sum(len(at) for at in received.values())
    status = np.full(n_known, UNDECIDED, dtype=np.int8)
    status[:n_own][blocked] = PASSED
    while True:
        for k in sequence:
            if status[k] != UNDECIDED:
                continue
            before = status[earlier[k]]
            if (before == TAKEN).any():
                status[k] = PASSED
            elif (before != UNDECIDED).all():
                status[k] = TAKEN
        theirs = exchange_with_peers(comm, list(sent), {q: status[at] for q, at in sent.items()})
        for q, at in received.items():
            status[at] = theirs[q]
        if not global_any(comm, (status[:n_own] == UNDECIDED).any()):
            return status


def positions_in_order(comm, columns, low, high):
    """(the position of each of this rank's items in the global order of every rank's items,
    the number of items of all ranks) (collective). columns: sort keys, the first the primary
    one, whose values lie in [low, high]; ties of them all by rank, then by index. Each item
    goes to the home rank of its stretch of [low, high] (equal stretches, in order), each home
    sorts its items, an exclusive scan of the homes' counts gives where its stretch starts, and
    the positions go back to the items' ranks."""
    primary = np.asarray(columns[0], dtype=np.float64)
    n = len(primary)
    stretch = (primary - low) / (high - low) if high > low else np.zeros(n)
    home = np.clip(np.floor(stretch * comm.size), 0, comm.size - 1).astype(np.int64)
    sent = {f"key{j}": np.asarray(c) for j, c in enumerate(columns)}
    sent.update(rank=np.full(n, comm.rank, dtype=np.int64), index=np.arange(n, dtype=np.int64))
    here = migrate(comm, home, sent)
    keys = [here[f"key{j}"] for j in range(len(columns))] + [here["rank"], here["index"]]
    order = np.lexsort(keys[::-1])
    start, total = owned_offset(comm, len(order))
    position = np.empty(len(order), dtype=np.int64)
    position[order] = start + np.arange(len(order), dtype=np.int64)
    back = migrate(comm, here["rank"], {"index": here["index"], "position": position})
    positions = np.empty(n, dtype=np.int64)
    positions[back["index"]] = back["position"]
    return positions, total
