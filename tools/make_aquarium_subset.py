"""Build tests/data/real/aquarium/ from the Roboflow "Aquarium Combined" v2 raw-1024 export
(CC BY 4.0; source, commit and licence in tests/data/real/SOURCES.md).

    python tools/make_aquarium_subset.py EXPORT_DIR tests/data/real/aquarium

EXPORT_DIR holds ``train/ valid/ test/`` (``images/`` + ``labels/``) as Roboflow writes them.
Changes made to the original (as CC BY asks to indicate): images with penguins or puffins
are left out (birds, not seafloor or water-column animals), the other five classes are
renumbered (fish, jellyfish, shark, starfish, stingray), a seeded subset of each split is
kept, and the images are resized to 512 px on their long side (JPEG quality 85).  YOLO
labels are fractions of the image size, so resizing leaves them unchanged.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

OLD = ["fish", "jellyfish", "penguin", "puffin", "shark", "starfish", "stingray"]
NEW = ["fish", "jellyfish", "shark", "starfish", "stingray"]
KEEP = {"train": 72, "valid": 16, "test": 32}
LONG_SIDE = 512


def main(src: Path, dst: Path) -> None:
    rng = np.random.default_rng(27)
    for split, n in KEEP.items():
        usable = []
        for lab in sorted((src / split / "labels").glob("*.txt")):
            rows = [ln.split() for ln in lab.read_text().splitlines() if ln.strip()]
            names = {OLD[int(r[0])] for r in rows}
            if rows and not names & {"penguin", "puffin"}:
                usable.append((lab, rows))
        chosen = [usable[i] for i in sorted(rng.choice(len(usable), n, replace=False))]
        (dst / split / "images").mkdir(parents=True, exist_ok=True)
        (dst / split / "labels").mkdir(parents=True, exist_ok=True)
        for lab, rows in chosen:
            image = src / split / "images" / (lab.stem + ".jpg")
            img = cv2.imread(str(image), cv2.IMREAD_COLOR)
            h, w = img.shape[:2]
            f = LONG_SIDE / max(h, w)
            img = cv2.resize(img, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)
            cv2.imwrite(
                str(dst / split / "images" / image.name), img, [cv2.IMWRITE_JPEG_QUALITY, 85]
            )
            out = [" ".join([str(NEW.index(OLD[int(r[0])])), *r[1:5]]) for r in rows]
            (dst / split / "labels" / lab.name).write_text("\n".join(out) + "\n")
    (dst / "data.yaml").write_text(
        "train: train/images\nval: valid/images\ntest: test/images\n\n"
        f"nc: {len(NEW)}\nnames: {NEW}\n"
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
