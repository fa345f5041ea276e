"""What a stored texture may hold: per kind, every array of the ``.a3t`` sidecar with its
dtype, its shape and the values it may take (docs/format.md prints this table).

A sidecar is checked against its kind's table twice, by ``core.store`` for ``load`` and
``info`` alike:

1. :func:`check_table`, on the array table the file *declares*, before any array is
   inflated: every name known (the kind's arrays, ``voxels``, the optional groups), none
   missing, each dtype one of those allowed, each shape the rule's (``"V"`` is the voxel count
   the header and the VDB agree on; other letters are bound by the first array that uses
   them and must agree everywhere after). An unknown kind or array is refused here, and so
   is a declared size that does not fit the voxel count.
2. :func:`check_values`, on the inflated arrays: floats finite and in range, and the
   cross-array rules (the improved type's per-voxel point counts sum to its points, its
   material indices lie in its material table).

Extending the format: a new array of a kind is one :class:`Array` line in that kind's table;
an optional array (or a set that comes together) is one entry in :data:`OPTIONAL`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

U1, U2, U4, F2, F4, F8, I8 = "|u1", "<u2", "<u4", "<f2", "<f4", "<f8", "<i8"
#: Integer counts and indices stored in the smallest unsigned type that holds them.
UINT = (U1, U2, U4)

#: Value rules: None (any value of the dtype), "nonneg" (finite, >= 0), "unit" (finite unit
#: vectors along the last axis), "bool" (0 or 1).
RULES = (None, "nonneg", "unit", "bool", "box")  # "box": 4-bit codes lo | hi << 4, hi >= lo
#: |length - 1| allowed for a stored unit vector (float64 directions of the basic type).
UNIT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Array:
    dtypes: tuple  # allowed stored dtypes (core.sidecar.DTYPES strings)
    shape: tuple  # ints, or dimension letters ("V": voxels; others bound on first use)
    values: str | None = None  # one of RULES

    def __post_init__(self):
        if self.values not in RULES:  # pragma: no cover - a table typo
            raise ValueError(f"unknown value rule {self.values!r}")


def _a(dtypes, *shape, values=None) -> Array:
    return Array(dtypes if isinstance(dtypes, tuple) else (dtypes,), tuple(shape), values)


#: Every kind's arrays (record i of a per-voxel array belongs to ``voxels[i]``).
KINDS = {
    "improved": {
        "count": _a(UINT, "V"),  # points kept per voxel
        "normal": _a(U2, "P", 2),  # octahedral 2 x 16 bits (core.quantize)
        "S": _a(F2, "P", values="nonneg"),
        "material": _a(UINT, "P"),  # into the mat_* table
        "tint": _a(U1, "P", 3),  # sRGB codes
        "rS": _a(F4, "V", values="nonneg"),  # the remainder's area
        "r_kd": _a(U1, "V", 3),
        "r_ks": _a(U1, "V"),
        "r_n": _a(F2, "V", values="nonneg"),
        "mat_kd": _a(F4, "T", 3, values="nonneg"),
        "mat_kd_back": _a(F4, "T", 3, values="nonneg"),
        "mat_ks": _a(F4, "T", values="nonneg"),
        "mat_n": _a(F4, "T", values="nonneg"),
        "mat_two_sided": _a(U1, "T", values="bool"),
    },
    "basic": {
        "dirs": _a(F8, "D", 3, values="unit"),
        "rho": _a(F2, "V", "D", values="nonneg"),
        "S": _a(F2, "V", "D", values="nonneg"),
        "kd": _a(U1, "V", "D", 3),
        "ks": _a(U1, "V", "D"),
        "n": _a(F2, "V", "D", values="nonneg"),
    },
    "isotropic": {
        "S": _a(F4, "V", values="nonneg"),
        "kd": _a(U1, "V", 3),
        "ks": _a(U1, "V"),
        "n": _a(F2, "V", values="nonneg"),
    },
}

#: Arrays every kind stores: the active voxels' sorted linear indices.
COMMON = {"voxels": _a(I8, "V")}

#: Optional groups, any kind: all of a group's arrays or none of them.
OPTIONAL = {
    "sheets": {  # core.sheets.VoxelSheets (``bake --sheets``)
        "sheet_phi": _a(U1, "V"),
        "sheet_main": _a(U4, "V"),
        "sheet_share": _a(U1, "V"),
    },
    "correlation": {  # core.correlation.VoxelCorrelation (the default model, ``bake``)
        "corr_omega": _a(U1, "V", 7),
        "corr_phi": _a(U1, "V"),
        "corr_size": _a(F2, "V", values="nonneg"),
    },
    "continuity": {  # core.correlation.VoxelCorrelation's main sheet (with "correlation")
        "corr_main": _a(U2, "V"),  # sheet id hashed to 16 bits (core.correlation.main_code)
        "corr_share": _a(U1, "V"),  # unorm8
        "corr_side": _a(U1, "V", 3),  # its unit area vector, x * 127 + 128 (all 128: none)
    },
    "extent": {  # core.subvoxel: the box the voxel's pieces occupy (with "correlation")
        "corr_extent": _a(U1, "V", 3, values="box"),  # per axis lo | hi << 4, 15ths of the voxel
    },
}

#: Optional groups that only mean something beside another one (group -> the group it needs).
NEEDS = {"continuity": "correlation", "extent": "correlation"}


def _fail(message):
    from .errors import FormatError

    return FormatError(message)


def allowed(kind: str) -> dict:
    """name -> Array of every array a sidecar of ``kind`` may hold."""
    table = dict(COMMON, **KINDS[kind])
    for group in OPTIONAL.values():
        table.update(group)
    return table


def check_kind(kind, where: str = "") -> None:
    if kind not in KINDS:
        raise _fail(f"{where}unknown texture kind {kind!r} (known: {', '.join(sorted(KINDS))})")


def check_table(kind: str, declared: dict, n_voxels: int, where: str = "") -> dict:
    """Check the arrays a file declares, ``declared`` name -> (dtype str, shape tuple), against
    ``kind``'s table with ``n_voxels`` voxels; returns the bound dimensions. Raises
    FormatError (message prefixed with ``where``) naming the first problem."""
    check_kind(kind, where)
    table = allowed(kind)
    unknown = sorted(set(declared) - set(table))
    if unknown:
        raise _fail(f"{where}unknown array {unknown[0]!r} in a {kind} texture "
                    f"(allowed: {', '.join(sorted(table))})")
    required = dict(COMMON, **KINDS[kind])
    for group, names in OPTIONAL.items():
        present = [n for n in names if n in declared]
        if present and len(present) != len(names):
            missing = [n for n in names if n not in declared]
            raise _fail(f"{where}optional arrays {group!r} come together: {missing[0]!r} is "
                        f"missing beside {present[0]!r}")
    for group, needed in NEEDS.items():
        if any(n in declared for n in OPTIONAL[group]) \
                and not any(n in declared for n in OPTIONAL[needed]):
            raise _fail(f"{where}optional arrays {group!r} need the group {needed!r} beside "
                        f"them ({', '.join(OPTIONAL[needed])})")
    for name in required:
        if name not in declared:
            raise _fail(f"{where}{kind} texture lacks the array {name!r}")
    dims = {"V": int(n_voxels)}
    for name, (dtype, shape) in declared.items():
        spec = table[name]
        if dtype not in spec.dtypes:
            raise _fail(f"{where}array {name!r} is {dtype}, a {kind} texture stores it as "
                        f"{' or '.join(spec.dtypes)}")
        if len(shape) != len(spec.shape):
            raise _fail(f"{where}array {name!r} has shape {list(shape)}, expected "
                        f"{len(spec.shape)} dimensions {_show(spec.shape)}")
        for got, want in zip(shape, spec.shape):
            bound = dims.setdefault(want, got) if isinstance(want, str) else want
            if got != bound:
                raise _fail(f"{where}array {name!r} has shape {list(shape)}, expected "
                            f"{_show(spec.shape)} with {_dims(dims)}")
    return dims


def _show(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _dims(dims: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in dims.items())


def check_values(kind: str, arrays: dict, dims: dict, params: dict, where: str = "") -> None:
    """Check the inflated ``arrays`` (as check_table accepted them) against the value rules
    and ``kind``'s cross-array rules; FormatError naming the first bad array."""
    table = allowed(kind)
    for name, a in arrays.items():
        rule = table[name].values
        if rule is None or a.size == 0:
            continue
        if a.dtype.kind == "f":
            finite = np.isfinite(a)
            if not finite.all():
                raise _fail(f"{where}array {name!r} holds {int((~finite).sum())} NaN or "
                            f"infinite values")
        if rule == "nonneg" and not (a >= 0).all():
            raise _fail(f"{where}array {name!r} holds negative values (min {a.min()!r})")
        elif rule == "bool" and not (a <= 1).all():
            raise _fail(f"{where}array {name!r} must hold 0 or 1, got {int(a.max())}")
        elif rule == "unit":
            err = np.abs(np.linalg.norm(a.astype(np.float64), axis=-1) - 1.0).max()
            if not err <= UNIT_TOLERANCE:
                raise _fail(f"{where}array {name!r} must hold unit vectors (length off by {err:.3g})")
        elif rule == "box" and not ((a >> 4) >= (a & 0x0F)).all():
            raise _fail(f"{where}array {name!r} holds a box whose upper bound is below its lower")
    if kind == "improved":
        total = int(arrays["count"].astype(np.int64).sum())
        if total != dims["P"]:
            raise _fail(f"{where}per-voxel point counts sum to {total}, but {dims['P']} "
                        f"points are stored")
        if dims["P"] and int(arrays["material"].max()) >= dims["T"]:
            raise _fail(f"{where}material index {int(arrays['material'].max())} outside the "
                        f"table of {dims['T']} materials")
    if kind == "basic":
        m = params.get("m")
        if isinstance(m, bool) or not (isinstance(m, (int, float)) and np.isfinite(m) and m > 0):
            raise _fail(f"{where}basic texture parameter m must be a positive number, got {m!r}")
        if dims["D"] < 1:
            raise _fail(f"{where}basic texture has no directions")
