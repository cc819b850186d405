"""The four representations and their extra head channels (models/README.md); torch-free so
data.py and its tests run without PyTorch."""

# Extra channels K per representation kind (polygons: one per ray).
EXTRA = {"box": 0, "oriented_box": 1, "ellipse": 1}


def rep_kind(rep: str) -> tuple[str, int]:
    """('polygon', 24) for 'polygon24'; (rep, 0) otherwise."""
    if rep.startswith("polygon"):
        return "polygon", int(rep[len("polygon"):] or 24)
    if rep not in EXTRA:
        raise ValueError(f"unknown representation {rep!r}")
    return rep, 0


def extra_channels(rep: str) -> int:
    kind, rays = rep_kind(rep)
    return rays if kind == "polygon" else EXTRA[kind]
