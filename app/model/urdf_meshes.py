"""A URDF's visual meshes: where its mesh references are on disk, and the text with
every reference made an absolute path (rules: :mod:`app.model.urdf`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from xml.etree import ElementTree


def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: Sequence[Path]) -> Path | None:
    """Where a URDF's mesh reference is on disk (rules: module docstring), or ``None``."""
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        package, _, inner = rest.partition("/")
        candidates = []
        for d in (*package_dirs, urdf_dir):
            candidates += [d / package / inner, d / inner]
        if urdf_dir.parent.name == package:
            candidates.append(urdf_dir.parent / inner)
    elif filename.startswith("file://"):
        candidates = [Path(filename[len("file://"):])]
    else:
        p = Path(filename)
        candidates = [p if p.is_absolute() else urdf_dir / p]
    return next((c.resolve() for c in candidates if c.is_file()), None)


def resolve_visuals(xml: str, urdf_dir: Path, package_dirs: Sequence[Path]
                    ) -> tuple[str, tuple[str, ...]]:
    """The URDF text with every mesh reference made an absolute path.

    A visual whose mesh is not found takes the link's collision geometry (found, or a
    primitive) or is removed.

    Returns:
        The text, and the mesh references that were not found (in file order, once each).
    """
    root = ElementTree.fromstring(xml)
    missing: list[str] = []

    def fix(geometry_owner: ElementTree.Element) -> bool:
        ok = True
        for mesh in geometry_owner.iter("mesh"):
            name = mesh.get("filename", "")
            found = resolve_mesh(name, urdf_dir, package_dirs)
            if found is None:
                ok = False
            else:
                mesh.set("filename", str(found))
        return ok

    for link in root.findall("link"):
        collisions = link.findall("collision")
        for visual in link.findall("visual"):
            names = [m.get("filename", "") for m in visual.iter("mesh")]
            if fix(visual):
                continue
            missing += [n for n in names if resolve_mesh(n, urdf_dir, package_dirs) is None]
            link.remove(visual)
            for col in collisions:
                if fix(col):
                    replacement = ElementTree.SubElement(link, "visual")
                    for part in col:
                        if part.tag in ("origin", "geometry"):
                            replacement.append(part)
                    break
    for col in root.iter("collision"):
        fix(col)
    return ElementTree.tostring(root, encoding="unicode"), tuple(dict.fromkeys(missing))


def visual_links(xml: str) -> set[str]:
    """Names of the links that carry a ``<visual>``."""
    root = ElementTree.fromstring(xml)
    return {link.get("name", "") for link in root.findall("link")
            if link.find("visual") is not None}
