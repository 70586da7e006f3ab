"""Scan one sol's downlink directory: every product read, every problem named (SPEC §3)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from epec_ground.base.errors import EpecError, InputError
from epec_ground.base.fileio import name_as_text
from epec_ground.downlink.lab import LAB_IMAGE_SUFFIXES, read_lab
from epec_ground.downlink.pds3 import is_pds3_path, read_pds3
from epec_ground.downlink.product import Problem, Product


def product_paths(directory: str | Path) -> list[Path]:
    """Image product files of a downlink directory, sorted by name (not recursive).

    Raises InputError when the directory itself cannot be listed.
    """
    directory = Path(directory)
    try:
        entries = sorted(p for p in directory.iterdir())
    except OSError as exc:
        raise InputError(f"cannot list downlink directory: {exc.strerror or exc}",
                         path=directory) from exc
    return [p for p in entries
            if p.is_file() and _has_product_name(p)]


def _has_product_name(path: Path) -> bool:
    return is_pds3_path(path) or path.suffix.lower() in LAB_IMAGE_SUFFIXES


def not_regular_products(directory: str | Path) -> list[Problem]:
    """Entries named like products that are not regular files (a broken link, a folder, a
    pipe or a device): named, never opened (a pipe would block the run)."""
    return [Problem(str(p), "not a regular file (broken link, folder, pipe or device); "
                            "not read")
            for p in sorted(Path(directory).iterdir())
            if _has_product_name(p) and not p.is_file()]


def read_product(path: str | Path) -> Product:
    """Read one product by its suffix: ``.IMG`` as PDS3, PNG/TIFF as a lab product. A file
    name that is not printable UTF-8 is refused (no uplink could record it)."""
    if name_as_text(Path(path).name) is None:
        raise InputError("file name is not printable UTF-8 text (a control character or a "
                         "byte that is not UTF-8); rename it", path=path)
    return read_pds3(path) if is_pds3_path(path) else read_lab(path)


def scan_downlink(directory: str | Path, *, images: bool = True
                  ) -> tuple[list[Product], list[Problem]]:
    """Read every product in ``directory``; a bad one becomes a Problem and the rest go on.

    Duplicate product ids keep the first file (by name) and name the others. With
    ``images=False`` each product's pixels are dropped once it is read (``image_dn`` None):
    a sol of any size is then held as labels only, and ``with_image`` reads each image again
    when its pair is measured (peak memory does not grow with the number of pairs).
    """
    products: list[Product] = []
    paths = product_paths(directory)
    problems: list[Problem] = not_regular_products(directory)
    seen: dict[str, str] = {}
    for path in paths:
        try:
            product = read_product(path)
        except EpecError as exc:
            problems.append(Problem(str(path), exc.reason))
            continue
        except MemoryError:
            problems.append(Problem(str(path), "not enough memory to read the image"))
            continue
        if product.product_id in seen:
            first = Path(seen[product.product_id]).name
            problems.append(Problem(
                str(path), f"duplicate product {product.product_id} (already read from {first})"
            ))
            continue
        seen[product.product_id] = str(path)
        products.append(product if images else dataclasses.replace(product, image_dn=None))
    return products, problems


def with_image(product: Product) -> Product:
    """The product with its pixels read again from its file, which must still hold the
    bytes first read (SHA-256): raises ``InputError`` naming it otherwise."""
    if product.image_dn is not None:
        return product
    again = read_product(product.path)
    if again.sha256 != product.sha256:
        raise InputError("changed while the sol was being processed (SHA-256 differs from "
                         "the first read)", path=product.path)
    return again
