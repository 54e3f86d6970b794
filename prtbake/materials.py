"""The glossy bake's material: roughness and metallic from a glTF asset, or given, and what it cannot model.

A glTF material's ``pbrMetallicRoughness`` gives ``roughnessFactor`` and
``metallicFactor`` (both default 1 in the glTF spec).  A glossy bake models
one material per mesh (:class:`prtbake.glossy.Material`): all the materials
the asset uses must agree, or ``--roughness`` / ``--metallic`` override
them.  A ``metallicRoughnessTexture`` is not read (the factors are used,
and a note says so).  Transmission, clearcoat, emission and the other
properties no bake models are named by the mesh loader's notes
(:func:`prtbake.material_files.gltf_material_notes`), once for every mode.  Other formats carry no such material: there ``--roughness`` is
needed and ``--metallic`` defaults to 0.
"""

from __future__ import annotations

from pathlib import Path

from .errors import PrtbakeError
from .glossy import Material

__all__ = ["glossy_material"]


def _gltf_tree(path: Path) -> dict:
    from .mesh import _gltf_json  # noqa: PLC2701 -- the loader's own glTF JSON reader, one copy

    return _gltf_json(path)


def glossy_material(mesh_path, roughness=None, metallic=None, log=None) -> Material:
    """The :class:`~prtbake.glossy.Material` of a glossy bake of ``mesh_path``.

    ``roughness`` / ``metallic`` (floats or None) override the asset's;
    ``log`` receives one-line notes (the material used, a roughness texture not read).
    Raises :class:`PrtbakeError` naming what is missing or ambiguous.
    """
    path = Path(mesh_path)
    notes = []
    r, m = roughness, metallic
    if path.suffix.lower() in (".gltf", ".glb"):
        tree = _gltf_tree(path)
        mats = tree.get("materials") or []
        used = sorted({p.get("material") for mesh in tree.get("meshes") or [] for p in mesh.get("primitives") or []
                       if p.get("material") is not None})
        pairs = set()
        for i in used:
            if not 0 <= i < len(mats):
                continue
            mat = mats[i]
            pbr = mat.get("pbrMetallicRoughness") or {}
            pairs.add((float(pbr.get("roughnessFactor", 1.0)), float(pbr.get("metallicFactor", 1.0))))
            name = mat.get("name", f"#{i}")
            if "metallicRoughnessTexture" in pbr:
                notes.append(f"material {name!r}: its metallicRoughnessTexture is not read (the factors are used)")
        if not used:
            pairs.add((1.0, 1.0))  # the glTF default material
        if len(pairs) > 1 and (r is None or m is None):
            listed = ", ".join(f"roughness {a:g} metallic {b:g}" for a, b in sorted(pairs))
            raise PrtbakeError(f"{path.name} has materials that differ ({listed}): a glossy bake models one "
                               "material; give --roughness R --metallic M")
        (ar, am), = pairs if len(pairs) == 1 else [(None, None)]
        r = ar if r is None else r
        m = am if m is None else m
    elif r is None:
        raise PrtbakeError(f"--mode glossy needs --roughness R for {path.suffix or 'this'} meshes "
                           "(only glTF carries a material; --metallic defaults to 0)")
    m = 0.0 if m is None else m
    try:
        mat = Material(r, m)
    except ValueError as exc:
        raise PrtbakeError(str(exc)) from None
    if log is not None:
        for n in notes:
            log(f"note: {n}")
        log(f"glossy material: roughness {mat.roughness:g} (GGX alpha {mat.alpha:g}), metallic {mat.metallic:g}")
    return mat
