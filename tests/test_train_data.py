"""gp_data.train.data: reading shards, normalisation, token-budget batching, collate."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

pytest_plugins = ["conftest_train"]  # the session data-set fixture (train_dataset)

from gp_data.dataset.reader import read_info_fingerprint
from gp_data.errors import GarmentError
from gp_data.train.batching import Key, TokenBudgetBatchSampler, pad_collate
from gp_data.train.data import GarmentDataset, Normalizer
from gp_data.train.flow import FlowNoise


@pytest.fixture(scope="module")
def straddling_dataset(tmp_path_factory):
    """Real fixtures at full resolution, shards of ~9k rows and fixed 1000-row groups (garments straddle).

    Written by conftest_train.write_dataset, not the builder, so it is not a valid build
    (no writer versions, no panels): the reader tests open it with verify=False."""
    from conftest_train import (  # after pytest_plugins registered the module
        sim_garments,
        write_dataset,
    )

    out = tmp_path_factory.mktemp("straddle")
    return write_dataset(out, sim_garments(max_points=3000), shard_rows=9000, row_group_rows=1000)


def _all_rows(root):
    """garment name -> (n, 6) float32 of the shards, read in full (the reference)."""
    man, _ = read_info_fingerprint(root)
    out = {}
    for s in man["shards"]:
        t = pq.read_table(root / s["path"])
        names = np.asarray(t.column("garment").to_pylist())
        vals = np.column_stack([t.column(c).to_numpy().astype(np.float32) for c in "uvxyz"]
                               + [t.column("boundary").to_numpy(zero_copy_only=False).astype(np.float32)])
        for g in np.unique(names):
            out[str(g)] = vals[names == g]
    return out


def test_reads_exact_rows_across_row_groups(straddling_dataset, tmp_path):
    ds = GarmentDataset(straddling_dataset, split="all", normalize=False, check=True, verify=False)
    ref = _all_rows(straddling_dataset)
    assert len(ds) == 5 and len(ds.shards) >= 2
    assert any(len(s) > 2 for s in ds._rg_starts)  # several row groups per shard
    for i, name in enumerate(ds.names):
        np.testing.assert_array_equal(ds.read(i), ref[name])
    # memory-mapped handles, and the flat decoded cache, read the same values
    dm = GarmentDataset(straddling_dataset, split="all", normalize=False, memory_map=True, verify=False)
    for i in range(len(dm)):
        np.testing.assert_array_equal(dm.read(i), ref[dm.names[i]])
    cache = tmp_path / "cache"
    dc = GarmentDataset(straddling_dataset, split="all", normalize=False, cache_dir=cache, verify=False)
    assert dc.cache_path.exists() and len(list(cache.iterdir())) == 1  # no temporary left behind
    for i in range(len(dc)):
        np.testing.assert_array_equal(dc.read(i), ref[dc.names[i]])
    again = GarmentDataset(straddling_dataset, split="all", normalize=False, cache_dir=cache, verify=False)
    assert again.cache_path == dc.cache_path
    torch.testing.assert_close(again[3]["particles"], torch.from_numpy(ref[again.names[3]]))


def test_normalizer_round_trip_and_stats(train_dataset):
    ds = GarmentDataset(train_dataset, split="all", normalize=False)
    _, fp = read_info_fingerprint(train_dataset)
    assert fp == __import__("hashlib").sha256((train_dataset / "dataset.json").read_bytes()).hexdigest()
    nz = ds.normalizer
    raw = np.concatenate([ds.read(i) for i in range(len(ds))])
    raw[::7, 5] = 1.0  # some boundary particles
    y = nz.normalize(raw)
    assert y.dtype == np.float32
    assert set(np.unique(y[:, 5])) == {-1.0, 1.0}
    # the train statistics standardise the train particles
    train = GarmentDataset(train_dataset, split="train", normalize=True)
    yt = np.concatenate([train[i]["particles"].numpy() for i in range(len(train))])
    np.testing.assert_allclose(yt[:, :5].mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(yt[:, :5].std(0), 1, atol=1e-4)
    back = nz.denormalize(y)
    np.testing.assert_array_equal(back[:, 5], raw[:, 5])
    np.testing.assert_allclose(back[:, :5], raw[:, :5], rtol=2 ** -23, atol=1e-4)
    assert np.abs(back[:, :5] - raw[:, :5]).max() <= np.spacing(np.abs(raw[:, :5]).max()) * 2
    # threshold at 0.5 after un-normalisation: slightly positive -> boundary, negative -> interior
    z = np.zeros((2, 6), np.float32)
    z[:, 5] = [0.01, -0.01]
    np.testing.assert_array_equal(nz.denormalize(z)[:, 5], [1.0, 0.0])
    assert Normalizer.from_dict(nz.to_dict()) == nz


def test_max_points_skips_and_counts(train_dataset):
    full = GarmentDataset(train_dataset, split="all")
    cut = int(np.sort(full.lengths)[2])
    ds = GarmentDataset(train_dataset, split="all", max_points=cut)
    assert ds.n_skipped == int((full.lengths > cut).sum()) >= 1
    assert len(ds) + ds.n_skipped == len(full)
    assert (ds.lengths <= cut).all()
    assert set(ds.skipped).isdisjoint(ds.names)


def test_bad_dataset_errors(tmp_path, train_dataset):
    with pytest.raises(GarmentError) as e:
        GarmentDataset(tmp_path)
    assert e.value.category == "missing_file" and e.value.file.endswith("dataset.json")
    bad = tmp_path / "bad"
    bad.mkdir()
    man = json.loads((train_dataset / "dataset.json").read_text())
    man["format"] = "gp_data/0"
    (bad / "dataset.json").write_text(json.dumps(man))
    with pytest.raises(GarmentError) as e:
        GarmentDataset(bad)
    assert e.value.category == "schema_violation" and e.value.field == "$.format"


def test_noise_is_a_function_of_seed_epoch_index(train_dataset):
    noise = FlowNoise(seed=3, t_mean=0.0, t_std=1.0, caption_dropout=0.5)
    ds = GarmentDataset(train_dataset, split="all", noise=noise)
    a, b, c = ds[Key(1, 0)], ds[Key(1, 0)], ds[Key(1, 1)]
    assert torch.equal(a["x0"], b["x0"]) and a["t"] == b["t"]
    assert not torch.equal(a["x0"], c["x0"])
    assert a["x0"].shape == a["particles"].shape and 0 < a["t"] < 1
    assert "x0" not in ds[1]  # plain int keys carry no noise
    ts = np.array([noise.draw(0, i, 1)[1] for i in range(2000)])
    logit = np.log(ts / (1 - ts))
    assert abs(logit.mean()) < 0.1 and abs(logit.std() - 1) < 0.1
    keeps = np.array([noise.draw(0, i, 1)[2] for i in range(2000)])
    assert 0.45 < keeps.mean() < 0.55


def test_stratified_times_keep_the_logit_normal_and_spread_every_batch():
    from scipy.stats import kstest, norm

    strat = FlowNoise(seed=3, t_mean=0.5, t_std=1.2, t_sampler="stratified")
    rand = FlowNoise(seed=3, t_mean=0.5, t_std=1.2)
    z = lambda f, e, i: (np.log(f.draw(e, i, 1)[1] / (1 - f.draw(e, i, 1)[1])) - 0.5) / 1.2
    zs = np.array([z(strat, e, i) for e in range(20) for i in range(100)])
    zr = np.array([z(rand, e, i) for e in range(20) for i in range(100)])
    assert kstest(zs, norm.cdf).statistic < 0.5 * kstest(zr, norm.cdf).statistic  # same law, lower discrepancy
    assert kstest(zs, norm.cdf).pvalue > 0.5
    # any 10 consecutive garments of a batch, and any garment's 10 successive epochs, spread over (0, 1)
    for u in (norm.cdf(zs.reshape(20, 100)[3, 40:50]), norm.cdf(zs.reshape(20, 100)[:10, 7])):
        assert np.diff(np.sort(np.concatenate([[0.0], u, [1.0]]))).max() < 0.25
    assert strat.draw(0, 1, 50)[0].tolist() == rand.draw(0, 1, 50)[0].tolist()  # the noise is not touched
    # caption dropout stays independent of t
    drop = FlowNoise(seed=3, caption_dropout=0.3, t_sampler="stratified")
    t, keep = map(np.array, zip(*[drop.draw(0, i, 1)[1:] for i in range(3000)]))
    assert 0.67 < keep.mean() < 0.73 and abs(t[keep].mean() - t[~keep].mean()) < 0.03


def test_ot_jitter_keeps_unit_gaussian_noise_closer_than_independent():
    rng = np.random.default_rng(1)
    x1s = [rng.normal(size=(100, 6)).astype(np.float32) * 0.3 + 1.0 for _ in range(30)]
    draws = {s: [FlowNoise(seed=4, pairing="ot", ot_jitter=s).draw(0, k, 100, x1=x1) for k, x1 in enumerate(x1s)]
             for s in (0.0, 0.5)}
    ind = [FlowNoise(seed=4).draw(0, k, 100, x1=x1)[0] for k, x1 in enumerate(x1s)]
    x0 = np.concatenate([d[0] for d in draws[0.5]])
    assert abs(x0.mean()) < 0.03 and abs(x0.std() - 1) < 0.03  # still N(0, I)
    cost = lambda xs: np.mean([((x1 - x0) ** 2).sum() for x1, x0 in zip(x1s, xs)])
    c_ot, c_jit, c_ind = cost([d[0] for d in draws[0.0]]), cost([d[0] for d in draws[0.5]]), cost(ind)
    assert c_ot < c_jit < c_ind
    assert [d[1:] for d in draws[0.0]] == [d[1:] for d in draws[0.5]]  # same t and caption flags


def test_repeated_keys_read_their_garment_with_their_own_noise(train_dataset):
    ds = GarmentDataset(train_dataset, split="all", noise=FlowNoise(seed=1))
    G = len(ds)
    a, b = ds[Key(1, 0)], ds[Key(1 + G, 0)]  # the second draw of garment 1 in a repeat=2 epoch
    assert a["index"] == b["index"] == 1
    assert torch.equal(a["particles"], b["particles"]) and a["caption"] == b["caption"]
    assert not torch.equal(a["x0"], b["x0"]) and a["t"] != b["t"]


def test_pad_collate_masks(train_dataset):
    ds = GarmentDataset(train_dataset, split="all", noise=FlowNoise())
    items = [ds[Key(i, 0)] for i in (0, 2, 3)]
    b = pad_collate(items)
    L = max(len(it["particles"]) for it in items)
    assert b["particles"].shape == (3, L, 6) and b["mask"].shape == (3, L)
    for k, it in enumerate(items):
        n = len(it["particles"])
        assert b["mask"][k, :n].all() and not b["mask"][k, n:].any()
        assert torch.equal(b["particles"][k, :n], it["particles"])
        assert torch.equal(b["x0"][k, :n], it["x0"])
        assert (b["particles"][k, n:] == 0).all()
    assert b["caption"] == [it["caption"] for it in items]


def test_dataloader_workers_give_identical_batches(train_dataset):
    ds = GarmentDataset(train_dataset, split="all", noise=FlowNoise(seed=1))
    out = []
    for workers in (0, 2):
        s = TokenBudgetBatchSampler(ds.lengths, 600, seed=5, with_epoch=True)
        s.set_epoch(2)
        dl = torch.utils.data.DataLoader(ds, batch_sampler=s, collate_fn=pad_collate, num_workers=workers)
        out.append(list(dl))
    assert len(out[0]) == len(out[1]) >= 2
    for a, b in zip(*out):
        for k in ("particles", "x0", "t", "mask", "index"):
            assert torch.equal(a[k], b[k])


# ----------------------------------------------------------------------------- sampler
def _lengths(n=1500, seed=0):
    return np.random.default_rng(seed).integers(50, 9000, n)


@pytest.mark.parametrize("block", [0, 3])
@pytest.mark.parametrize("world", [1, 2, 3, 4])
def test_sampler_partitions_every_epoch(world, block):
    lengths = _lengths()
    key = np.random.default_rng(9).permutation(len(lengths))  # storage order unrelated to the index
    budget, max_points = 8 * 8192, 8192  # >= 2 × world × max_points: the budget always holds
    samplers = [TokenBudgetBatchSampler(lengths, budget, seed=7, world_size=world, rank=r, max_points=max_points,
                                        shuffle_block=block, storage_key=key)
                for r in range(world)]
    valid = set(np.flatnonzero(lengths <= max_points).tolist())
    assert samplers[0].n_skipped == int((lengths > max_points).sum()) > 0
    orders = []
    for epoch in range(3):
        per_rank = []
        for s in samplers:
            s.set_epoch(epoch)
            per_rank.append(list(s))
        counts = {len(p) for p in per_rank}
        assert len(counts) == 1, "every rank must yield the same number of batches"
        seen = [i for p in per_rank for b in p for i in b]
        assert len(seen) == len(set(seen)), "a garment was duplicated"
        assert set(seen) == valid, "a garment was lost"
        for step in range(len(per_rank[0])):
            parts = [per_rank[r][step] for r in range(world)]
            assert all(len(p) >= 1 for p in parts)
            glob = [i for p in parts for i in p]
            assert len(glob) * lengths[glob].max() <= budget
        orders.append(seen)
    assert orders[0] != orders[1]


def test_sampler_is_world_size_independent_and_resumable():
    lengths = _lengths(800, seed=1)
    one = TokenBudgetBatchSampler(lengths, 6 * 8192, seed=3, max_points=8192)
    two = [TokenBudgetBatchSampler(lengths, 6 * 8192, seed=3, world_size=2, rank=r, max_points=8192) for r in (0, 1)]
    one.set_epoch(4)
    ref = list(one)
    for s in two:
        s.set_epoch(4)
    a, b = list(two[0]), list(two[1])
    assert len(ref) == len(a) == len(b)
    for g, x, y in zip(ref, a, b):
        assert sorted(g) == sorted(x + y)  # 2 ranks see exactly the 1-rank global batch, step for step
        # balanced: particle loads within one garment of each other
        assert abs(lengths[x].sum() - lengths[y].sum()) <= lengths[g].max()
    for world in (3, 4):  # the global plan is the same for any number of ranks
        s = TokenBudgetBatchSampler(lengths, 6 * 8192, seed=3, world_size=world, rank=world - 1, max_points=8192)
        assert all(np.array_equal(x, y) for x, y in zip(s.global_batches(4), one.global_batches(4)))
    # the leftover last batch was rebalanced, not left with a single garment
    sizes = [len(b) for b in one.global_batches(4)]
    assert min(sizes) >= 0.4 * np.median(sizes)
    one.set_epoch(4, position=5)
    assert list(one) == ref[5:]
    same = TokenBudgetBatchSampler(lengths, 6 * 8192, seed=3, max_points=8192)
    same.set_epoch(4)
    assert list(same) == ref
    other = TokenBudgetBatchSampler(lengths, 6 * 8192, seed=4, max_points=8192)
    other.set_epoch(4)
    assert list(other) != ref


def test_block_shuffle_visits_storage_blocks_one_at_a_time():
    lengths = _lengths(3000, seed=5).clip(max=8192)
    key = np.random.default_rng(1).permutation(len(lengths))
    budget, k = 8 * 8192, 4
    s = TokenBudgetBatchSampler(lengths, budget, seed=0, max_points=8192, shuffle_block=k, storage_key=key)
    order = np.argsort(key)
    blk = np.empty(len(lengths), np.int64)
    blk[order] = (np.cumsum(lengths[order]) - 1) // (k * budget)  # the storage block of every garment
    n_blocks = int(blk.max()) + 1
    assert n_blocks >= 8
    firsts = []
    for epoch in (0, 1):
        plan = s.global_batches(epoch)
        assert sorted(np.concatenate(plan).tolist()) == list(range(len(lengths)))
        # a batch holds garments of one block, or of two consecutive visits where it straddles
        assert all(len(set(blk[b].tolist())) <= 2 for b in plan)
        first = [int(blk[b[0]]) for b in plan]
        runs = [first[0]] + [y for x, y in itertools.pairwise(first) if y != x]
        assert sorted(runs) == list(range(n_blocks)), "each block must be served in one contiguous run"
        firsts.append(runs)
    assert firsts[0] != firsts[1] and firsts[0] != sorted(firsts[0])  # visiting order is shuffled per epoch
    # inside a block, batches are shuffled: not in packing (length-sorted) order
    plan = s.global_batches(0)
    longest = [int(lengths[b].max()) for b in plan]
    assert longest != sorted(longest)


def test_block_shuffle_decodes_each_row_group_about_once(tmp_path):
    from conftest_train import sim_garments, write_dataset

    root = write_dataset(tmp_path / "d", sim_garments(max_points=800, copies=12), garments_per_group=3)
    probe = GarmentDataset(root, split="all", verify=False)
    n_groups = sum(len(x) - 1 for x in probe._rg_starts)
    group_mb = max(int(probe.lengths.sum()) * 24 / n_groups, 1) / 2**20
    budget = 2 * int(probe.lengths.max())
    decoded, batches = {}, {}
    for block in (0, 2):
        ds = GarmentDataset(root, split="all", rowgroup_cache_mb=4.5 * group_mb, noise=FlowNoise(seed=1),
                            verify=False)
        s = TokenBudgetBatchSampler(ds.lengths, budget, seed=3, with_epoch=True, shuffle_block=block,
                                    storage_key=ds.storage_key)
        batches[block] = [pad_collate([ds[k] for k in b]) for b in s]
        decoded[block] = ds.decoded_groups
    assert n_groups == 20
    n_blocks = -(-int(probe.lengths.sum()) // (2 * budget))
    assert decoded[2] <= n_groups + n_blocks  # each group once, plus a re-read where a block straddles it
    assert decoded[0] > 1.5 * decoded[2]
    # the cache changes nothing read: the same garments carry the same particles and noise
    by_index = lambda bs: {int(i): (b["particles"][j, :b["lengths"][j]], b["x0"][j, :b["lengths"][j]])
                           for b in bs for j, i in enumerate(b["index"])}
    a, c = by_index(batches[0]), by_index(batches[2])
    assert a.keys() == c.keys() == set(range(len(probe)))
    assert all(torch.equal(a[i][0], c[i][0]) and torch.equal(a[i][1], c[i][1]) for i in a)
    # normalising whole cached groups equals normalising each garment (cache 0), bit for bit
    plain = GarmentDataset(root, split="all", rowgroup_cache_mb=0, verify=False)
    assert all(torch.equal(plain[i]["particles"], a[i][0]) for i in a)


def test_sampler_padding_efficiency_and_merging():
    lengths = _lengths(3000, seed=2).clip(max=8192)
    s = TokenBudgetBatchSampler(lengths, 16 * 8192, seed=0, max_points=8192, sort_window=32)
    batches = s.global_batches(0)
    real = sum(int(lengths[b].sum()) for b in batches)
    padded = sum(len(b) * int(lengths[b].max()) for b in batches)
    assert real / padded > 0.9
    assert np.mean([len(b) * lengths[b].max() for b in batches]) > 0.8 * 16 * 8192
    # a budget below world × longest forces merges: still >= world garments per global batch
    tight = TokenBudgetBatchSampler(lengths[:200], 8192, seed=0, world_size=4, rank=0, max_points=8192)
    assert all(len(b) >= 4 for b in tight.global_batches(0))
    assert sorted(np.concatenate(tight.global_batches(0)).tolist()) == list(range(200))


def test_ot_pairing_permutes_the_same_noise():
    rng = np.random.default_rng(0)
    x1 = rng.normal(size=(120, 6)).astype(np.float32)
    ind = FlowNoise(seed=2, pairing="independent").draw(1, 5, 120, x1=x1)
    ot = FlowNoise(seed=2, pairing="ot").draw(1, 5, 120, x1=x1)
    assert ot[1:] == ind[1:]  # same t and caption flag
    # the same noise rows (a permutation: still N(0, I)), paired to cost less than the identity pairing
    np.testing.assert_array_equal(np.sort(ot[0], axis=0), np.sort(ind[0], axis=0))
    cost = lambda x0: float(((x1 - x0) ** 2).sum())
    assert cost(ot[0]) < 0.6 * cost(ind[0])
    with pytest.raises(ValueError):
        FlowNoise(pairing="ot").draw(0, 0, 3000, x1=np.zeros((3000, 6), np.float32))
