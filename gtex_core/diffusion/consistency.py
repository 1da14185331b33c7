"""Cross-view style consistency (paper Sec. 3.3.2) as plain tensor functions.

A batch that the host hands to the UNet holds whole chunks (cond, uncond, ...) of N views each, views in camera
order inside every chunk: batch index ``b = chunk * N + view``. Self-attention then attends to keys and values of
the views in a view's *scope* (all N views in the paper), and group normalisation takes its statistics over
(C / G, N, H, W) per chunk instead of (C / G, H, W) per image.

The paper names the memory of all-view attention as its main limitation; the "neighbours" scope keeps the style
link (every view also attends to the reference view 0) at a fixed number of views per query, so it scales to
many views.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..errors import GTexError

SCOPES = ("all", "neighbours")


class ConsistencyError(GTexError):
    """Inconsistent batch layout or options; the message says what was expected."""


def views_per_chunk(batch: int, chunks: int) -> int:
    """N from the batch size and the number of cond/uncond chunks (``len(cond_or_uncond)``)."""
    if chunks < 1 or batch % chunks:
        raise ConsistencyError(f"a batch of {batch} cannot hold {chunks} equal cond/uncond chunks")
    return batch // chunks


def scope_indices(num_views: int, scope: str = "all", scope_views: int = 4) -> torch.Tensor:
    """(N, K) view indices each view attends to.

    "all": every view attends to all N views (K = N). "neighbours": view i attends to the reference view 0,
    itself, then its nearest views in camera order (i+1, i-1, i+2, ...; cyclic), K = min(N, scope_views)
    distinct views. Keys are a set: their order does not change attention.
    """
    if scope not in SCOPES:
        raise ConsistencyError(f"attention scope must be one of {SCOPES}, got '{scope}'")
    if scope == "all" or scope_views >= num_views:
        return torch.arange(num_views).expand(num_views, num_views).clone()
    if scope_views < 2:
        raise ConsistencyError(f"scope_views must be >= 2 (the reference view and the view itself), got {scope_views}")
    rows = []
    for i in range(num_views):
        order = [0, i]
        for d in range(1, num_views):
            order += [(i + d) % num_views, (i - d) % num_views]
        seen = []
        for j in order:
            if j not in seen:
                seen.append(j)
            if len(seen) == scope_views:
                break
        rows.append(seen)
    return torch.tensor(rows)


def gather_views(tokens: torch.Tensor, num_views: int, scope: torch.Tensor) -> torch.Tensor:
    """Concatenate, for every batch element, the tokens of the views in its scope.

    Args:
        tokens: (B, L, C) with B = chunks * N.
        scope: (N, K) from :func:`scope_indices`.
    Returns:
        (B, K * L, C): element ``chunk * N + i`` holds views ``scope[i]`` of its chunk, concatenated.
    """
    b, length, c = tokens.shape
    if b % num_views:
        raise ConsistencyError(f"batch {b} is not a multiple of {num_views} views")
    g = b // num_views
    grouped = tokens.reshape(g, num_views, length, c)
    picked = grouped[:, scope.to(tokens.device)]  # (G, N, K, L, C)
    return picked.reshape(b, scope.shape[1] * length, c)


def cross_view_group_norm(x: torch.Tensor, num_views: int, num_groups: int, weight=None, bias=None,
                          eps: float = 1e-5) -> torch.Tensor:
    """Group norm whose statistics span (C / G, N, H, W) for each chunk of N views.

    Args:
        x: (B, C, *spatial) with B = chunks * N, views consecutive within a chunk.
    Returns:
        Same shape as ``x``.
    """
    b, c = x.shape[:2]
    if b % num_views:
        raise ConsistencyError(f"batch {b} is not a multiple of {num_views} views")
    g = b // num_views
    spatial = x.shape[2:]
    grouped = x.reshape(g, num_views, c, *spatial).transpose(1, 2)  # (G, C, N, *spatial)
    out = F.group_norm(grouped, num_groups, weight, bias, eps)
    return out.transpose(1, 2).reshape(x.shape)


#: Above this many bytes of attention scores, joint attention runs in query chunks of its own (see below).
JOINT_ATTENTION_SCORE_BUDGET = 512 * 2**20


def joint_spatial_attention(attention, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, num_views: int,
                            score_budget: int | None = None):
    """All-view attention for (B, C, H, W) maps (the VAE's mid-block attention): the N views of a group become
    one image of N * H rows, so every query sees every view's keys and no key is duplicated.

    ``attention(q, k, v)`` is the host's own kernel for (B, C, H, W) inputs; it runs the joined image when its
    (N H W)² scores fit ``score_budget`` bytes (default :data:`JOINT_ATTENTION_SCORE_BUDGET`). Larger ones
    (4 views at 1024²: 65536 tokens, 17 GB of fp32 scores) run as softmax(q k^T / sqrt(C)) v over query chunks
    of that budget (``scaled_dot_product_attention``), since the host's slicing kernel sizes its slices by the
    free memory it sees and took 15 GB of RAM on a CPU.
    """
    b, c, h, w = q.shape
    if b % num_views:
        raise ConsistencyError(f"batch {b} is not a multiple of {num_views} views")
    g = b // num_views

    def join(t):
        return t.reshape(g, num_views, t.shape[1], h, w).transpose(1, 2).reshape(g, t.shape[1], num_views * h, w)

    score_budget = JOINT_ATTENTION_SCORE_BUDGET if score_budget is None else int(score_budget)
    tokens = num_views * h * w
    if tokens * tokens * q.element_size() * g <= score_budget:
        out = attention(join(q), join(k), join(v))
    else:
        qs, ks, vs = (join(t).flatten(2).transpose(1, 2)[:, None] for t in (q, k, v))  # (G, 1, L, C)
        chunk = max(1, score_budget // (tokens * q.element_size() * g))
        out = torch.empty_like(qs)
        for start in range(0, tokens, chunk):
            out[:, :, start:start + chunk] = F.scaled_dot_product_attention(qs[:, :, start:start + chunk], ks, vs)
        out = out[:, 0].transpose(1, 2).reshape(g, c, num_views * h, w)
    return out.reshape(g, out.shape[1], num_views, h, w).transpose(1, 2).reshape(b, out.shape[1], h, w)


def joint_cross_view_attention(attention, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, num_views: int,
                               image_tokens: int, scope: torch.Tensor, token_dim: int = 1,
                               out_token_dim: int = 1, heads: int = 1,
                               score_budget: int | None = None) -> torch.Tensor:
    """Cross-view attention inside a transformer's joint attention (FLUX, SD3: text tokens first, then the
    image's): every view's image tokens attend to its own text tokens and to the image tokens of the
    views in its scope; text tokens attend as the block has them (their own view's text and image).

    ``attention(q, k, v)`` is the host's own kernel for this call (its head count, layout and options bound);
    it takes keys longer than the queries. The image queries' scores grow as (N L)² per head for scope "all"
    (4 FLUX views at 1024²: 4096 image tokens each, 16384 keys, 24 heads: 3.2 GB of bf16 scores per view):
    where they would pass ``score_budget`` bytes (default :data:`JOINT_ATTENTION_SCORE_BUDGET`, as for the VAE's
    joint attention) the image queries run in chunks that fit it, so a kernel that keeps its whole score
    matrix (the host's basic and sliced ones) stays bounded too.

    Args:
        q, k, v: the call's tensors, tokens on axis ``token_dim`` (1 for (B, L, H D), 2 for (B, H, L, D)),
            B = chunks * N views.
        image_tokens: the image tokens among the L (the last ones); L - image_tokens text tokens come first.
        scope: (N, K) from :func:`scope_indices`.
        out_token_dim: the token axis of what ``attention`` returns.
        heads: the call's attention heads (for the size of its scores).
    Returns:
        What ``attention(q, k, v)`` would return, with the image queries' rows attending across views.
    """
    length = q.shape[token_dim]
    text = length - int(image_tokens)
    if text < 0 or k.shape[token_dim] != length:
        raise ConsistencyError(f"{image_tokens} image tokens in a joint attention of {length} queries and "
                               f"{k.shape[token_dim]} keys")

    def tokens_first(t):  # (B, L, rest) with the token axis first after the batch
        moved = t.movedim(token_dim, 1)
        return moved.reshape(moved.shape[0], moved.shape[1], -1), moved.shape[2:]

    def back(t, rest):
        return t.reshape(t.shape[0], t.shape[1], *rest).movedim(1, token_dim)

    extended = []
    for t in (k, v):
        flat, rest = tokens_first(t)
        others = gather_views(flat[:, text:].contiguous(), num_views, scope)  # (B, K L_img, rest)
        extended.append(back(torch.cat([flat[:, :text], others], dim=1), rest))
    image = length - text
    keys = extended[0].shape[token_dim]
    budget = JOINT_ATTENTION_SCORE_BUDGET if score_budget is None else int(score_budget)
    rows = q.shape[0] * max(int(heads), 1) * q.element_size() * keys  # score bytes per image query
    chunk = max(1, min(image, budget // max(rows, 1)))
    parts = [attention(q.narrow(token_dim, start, min(chunk, length - start)), extended[0], extended[1])
             for start in range(text, length, chunk)]
    image_out = parts[0] if len(parts) == 1 else torch.cat(parts, dim=out_token_dim)
    if text == 0:
        return image_out
    text_out = attention(q.narrow(token_dim, 0, text), k, v)
    return torch.cat([text_out, image_out], dim=out_token_dim)
