"""Reference answers to region queries that do not use the encoder (section 3.1 study).

- :func:`class_prior` — per class, the majority answer on the training queries.
- :func:`volume_rule` — per class, "positive if the box is at least this large", the threshold
  fitted on the training queries (box size is the shortcut that matched queries remove).
- :func:`tile_rule` — looks the class up in a per-class map of the grid cut into square xy tiles
  of ``tile_cells`` (full height): positive if any tile the box overlaps holds the class.
  Non-learned; 32 cells = 4 m and 8 cells = 1 m on the paper's grid.
- :func:`histogram_mlp` — an MLP on [the grid's global class histogram; Fourier features of the
  box; the class], trained while its held-out loss improves: everything but geometry.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

Item = tuple[Mapping[str, np.ndarray], np.ndarray, np.ndarray]  # (grid, queries, labels)


def _cat(items: Sequence[Item]) -> tuple[np.ndarray, np.ndarray]:
    q = np.concatenate([np.asarray(i[1]).astype(np.int64) for i in items]) if items else np.zeros((0, 7), np.int64)
    lab = np.concatenate([np.asarray(i[2]) for i in items]) if items else np.zeros(0, np.uint8)
    return q, lab


def class_prior(train: Sequence[Item], test: Sequence[Item]) -> np.ndarray:
    q, lab = _cat(train)
    rate = {int(c): float(lab[q[:, 6] == c].mean()) for c in np.unique(q[:, 6])}
    tq, _ = _cat(test)
    return np.array([rate.get(int(c), 0.0) >= 0.5 for c in tq[:, 6]], dtype=np.uint8)


def _volume(q: np.ndarray) -> np.ndarray:
    return np.prod(q[:, 3:6] - q[:, :3], axis=1)


def volume_rule(train: Sequence[Item], test: Sequence[Item]) -> np.ndarray:
    q, lab = _cat(train)
    vol = _volume(q)
    thresholds = {}
    for c in np.unique(q[:, 6]):
        sel = q[:, 6] == c
        v, y = vol[sel], lab[sel]
        best, best_t = -1.0, np.inf
        for t in np.unique(v):
            pred = v >= t
            rates = [np.mean(pred[y == k] == k) for k in (0, 1) if np.any(y == k)]
            if np.mean(rates) > best:
                best, best_t = float(np.mean(rates)), t
        thresholds[int(c)] = best_t
    tq, _ = _cat(test)
    tv = _volume(tq)
    return np.array([tv[i] >= thresholds.get(int(c), np.inf) for i, c in enumerate(tq[:, 6])], dtype=np.uint8)


def tile_rule(test: Sequence[Item], tile_cells: int) -> np.ndarray:
    out = []
    for grid, queries, _ in test:
        coords = np.asarray(grid["coords"]).astype(np.int64)
        cell = np.repeat(np.arange(len(coords)), np.diff(np.asarray(grid["offsets"]).astype(np.int64)))
        classes = np.asarray(grid["classes"]).astype(np.int64)
        tiles = {(int(c), int(tx), int(ty)) for c, tx, ty in
                 zip(classes, coords[cell, 0] // tile_cells, coords[cell, 1] // tile_cells, strict=True)}
        for x1, y1, _, x2, y2, _, c in np.asarray(queries).astype(np.int64):
            hit = any((int(c), tx, ty) in tiles for tx in range(x1 // tile_cells, (x2 - 1) // tile_cells + 1)
                      for ty in range(y1 // tile_cells, (y2 - 1) // tile_cells + 1))
            out.append(hit)
    return np.array(out, dtype=np.uint8)


def histogram_features(grid: Mapping[str, np.ndarray], queries: np.ndarray, num_classes: int = 150,
                       fourier: int = 4) -> np.ndarray:
    import torch

    from vln3d.models.region_query import box_features

    hist = np.bincount(np.asarray(grid["classes"]).astype(np.int64), weights=np.asarray(grid["counts"]),
                       minlength=num_classes)[:num_classes]
    hist = np.log1p(hist) / 10.0
    shape = tuple(int(v) for v in np.asarray(grid["shape"]))
    q = torch.from_numpy(np.asarray(queries).astype(np.int64))
    box = box_features(q, shape, fourier).numpy()
    onehot = np.eye(num_classes, dtype=np.float32)[np.asarray(queries)[:, 6].astype(np.int64)]
    return np.hstack([np.broadcast_to(hist, (len(q), num_classes)), box, onehot]).astype(np.float32)


def histogram_mlp(train: Sequence[Item], test: Sequence[Item], seed: int = 0, max_epochs: int = 200,
                  patience: int = 10) -> np.ndarray:
    import torch
    from torch import nn

    torch.manual_seed(seed)
    X = np.concatenate([histogram_features(g, q) for g, q, _ in train])
    y = _cat(train)[1].astype(np.int64)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(X))
    cut = max(1, len(X) // 10)
    val, tr = perm[:cut], perm[cut:]
    Xt, yt = torch.from_numpy(X), torch.from_numpy(y)
    model = nn.Sequential(nn.Linear(X.shape[1], 256), nn.GELU(), nn.Linear(256, 256), nn.GELU(), nn.Linear(256, 2))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    best, best_state, waited = np.inf, None, 0
    for _ in range(max_epochs):
        model.train()
        for b in np.array_split(rng.permutation(tr), max(1, len(tr) // 256)):
            loss = nn.functional.cross_entropy(model(Xt[b]), yt[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            v = float(nn.functional.cross_entropy(model(Xt[val]), yt[val]))
        if v < best - 1e-4:
            best, best_state, waited = v, {k: t.clone() for k, t in model.state_dict().items()}, 0
        else:
            waited += 1
            if waited >= patience:
                break
    if best_state is not None:
        model.load_state_dict(best_state)
    Xs = np.concatenate([histogram_features(g, q) for g, q, _ in test]) if test else np.zeros((0, X.shape[1]))
    with torch.no_grad():
        return model(torch.from_numpy(Xs.astype(np.float32))).argmax(1).numpy().astype(np.uint8)


def all_baselines(train: Sequence[Item], test: Sequence[Item], seed: int = 0, tiles: Sequence[int] = (32, 8),
                  max_epochs: int = 200, patience: int = 10) -> dict[str, dict[str, float]]:
    """Accuracy and balanced accuracy of every reference above on ``test``, fitted on ``train``
    (keys: class_prior, volume_rule, tile_<cells> for each tile size, histogram_mlp)."""
    from vln3d.models.pretraining import balanced_accuracy

    _, truth = _cat(test)
    preds = {"class_prior": class_prior(train, test), "volume_rule": volume_rule(train, test)}
    for t in tiles:
        preds[f"tile_{t}"] = tile_rule(test, t)
    preds["histogram_mlp"] = histogram_mlp(train, test, seed, max_epochs, patience)
    out = {}
    for name, pred in preds.items():
        acc, bacc = balanced_accuracy(pred, truth)
        out[name] = {"acc": round(acc, 4), "bacc": round(bacc, 4), "n": len(truth)}
    return out
