"""Cross-view joint attention on flow-matching transformers: memory of the scores, and the bound. Prints a table.

    python benchmarks/bench_flow_attention.py [--views 4] [--budget-mib 512]

For each family (the heads and text tokens of its full-size model) at 512² and 1024² views: the image tokens per
view (latent / 8, patches of 2), the keys an image query sees with scope "all" (its text + N views' image tokens)
and "reference + neighbours" (3 views), the bytes the scores of one attention call would hold if a kernel kept
them whole (bf16, batch N views x 2 with CFG; FLUX dev and schnell run without CFG: x 1), and what the bound of
``gtex_core.diffusion.consistency.joint_cross_view_attention`` keeps at most (query chunks within the budget), with the
number of chunks. The plain joint attention (no cross-view) is given for comparison. Then a check that the bound
runs as computed: the query chunk sizes it hands the kernel for a scaled-down call.
"""

from __future__ import annotations

import argparse

import torch

#: family: (heads, text tokens of its usual prompt encoding, CFG batch)
FAMILIES = {
    "FLUX.1 dev": (24, 512, 1),
    "SD3.5 Large": (38, 333, 2),
    "SD3.5 Medium": (24, 333, 2),
    "Qwen-Image": (24, 256, 2),
}
BF16 = 2


def rows(views: int, budget: int):
    out = []
    for family, (heads, text, cfg) in FAMILIES.items():
        for side in (512, 1024):
            image = (side // 8 // 2) ** 2
            batch = views * cfg
            plain = batch * heads * (text + image) * (text + image) * BF16
            for scope, seen in (("all", views), ("reference + neighbours", min(3, views))):
                keys = text + seen * image
                whole = batch * heads * image * keys * BF16
                per_query = batch * heads * keys * BF16
                chunk = max(1, min(image, budget // per_query))
                chunks = -(-image // chunk)
                out.append((family, f"{side}²", scope, image, keys, plain, whole, chunk * per_query, chunks))
    return out


def measured_chunks() -> list[int]:
    """The query chunk sizes the bound runs for a FLUX-1024²-shaped call scaled down (64 image tokens per view,
    4 views, 2 heads) at a budget of 8 queries' worth: the same arithmetic as the table."""
    from comfyui_genesistex.gtex_core.diffusion import consistency as gc

    views, heads, text, image, dim = 4, 2, 8, 64, 16
    q, k, v = (torch.randn(views, heads, text + image, dim) for _ in range(3))
    sizes: list[int] = []

    def attention(qq, kk, vv):
        sizes.append(qq.shape[2])
        return torch.nn.functional.scaled_dot_product_attention(qq, kk, vv)

    per_query = views * heads * (text + views * image) * 4
    gc.joint_cross_view_attention(attention, q, k, v, views, image, gc.scope_indices(views), token_dim=2,
                                  out_token_dim=2, heads=heads, score_budget=8 * per_query)
    return sizes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--budget-mib", type=int, default=512)
    args = ap.parse_args()
    budget = args.budget_mib * 2**20
    gib = 2**30
    print("| family | views | scope | image tokens / view | keys / image query | plain joint scores (GiB) | "
          "cross-view scores, whole (GiB) | bounded to (GiB) | query chunks |")
    print("|---|---|---|---|---|---|---|---|---|")
    for family, side, scope, image, keys, plain, whole, bounded, chunks in rows(args.views, budget):
        print(f"| {family} | {args.views} x {side} | {scope} | {image} | {keys} | {plain / gib:.2f} | "
              f"{whole / gib:.2f} | {min(bounded, whole) / gib:.2f} | {chunks} |")
    print(f"\nbound check (4 views x 64 image tokens, a budget of 8 queries; the last call is the text queries): "
          f"chunks {measured_chunks()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
