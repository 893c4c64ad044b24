"""k-means for codebook initialisation."""

from __future__ import annotations

import torch

from .nearest import nearest_codeword, sample_by_weight

def kmeans(samples: torch.Tensor, num_clusters: int, iterations: int = 10) -> tuple[torch.Tensor, torch.Tensor]:
    """Lloyd's k-means with error-weighted re-seeding of empty clusters.

    Background-dominated BEV maps contain thousands of near-identical vectors, so a
    random start leaves many clusters empty; each empty cluster is re-seeded on a sample
    drawn with probability proportional to its squared distance from its centroid,
    which places codes on the poorly represented (foreground) vectors.

    Args:
        samples: [M, D] float32.
        num_clusters: K.
        iterations: Lloyd iterations.

    Returns:
        centroids [K, D] and cluster sizes [K] (float32) of the final assignment.
    """
    start = torch.randperm(samples.shape[0], device=samples.device)[:num_clusters]
    if start.numel() < num_clusters:
        extra = torch.randint(samples.shape[0], (num_clusters - start.numel(),), device=samples.device)
        start = torch.cat([start, extra])
    centroids = samples[start].clone()
    for _ in range(iterations):
        assignment = nearest_codeword(samples, centroids)
        sizes = torch.bincount(assignment, minlength=num_clusters).to(samples.dtype)
        sums = torch.zeros_like(centroids).index_add_(0, assignment, samples)
        filled = sizes > 0
        centroids[filled] = sums[filled] / sizes[filled, None]
        empty = (~filled).nonzero().flatten()
        if empty.numel():
            error = (samples - centroids[assignment]).square().sum(dim=1)
            centroids[empty] = samples[sample_by_weight(error, empty.numel())]
    assignment = nearest_codeword(samples, centroids)
    sizes = torch.bincount(assignment, minlength=num_clusters).to(samples.dtype)
    return centroids, sizes
