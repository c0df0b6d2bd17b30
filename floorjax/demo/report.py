"""A small markdown report writer: sections of text, tables and PNG figures, written atomically.

Used by ``floorjax demo`` and the experiments. Figures are matplotlib figures (Agg backend) or images
(uint8 RGB arrays); everything lands in one folder with ``report.md`` at its root.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np


def _atomic_write(path: Path, data: bytes) -> None:
    from floorjax.io import atomic_write_bytes

    atomic_write_bytes(path, data)


class Report:
    """Collects markdown blocks and figures; ``save()`` writes ``report.md`` (atomically, last)."""

    def __init__(self, out_dir, title: str):
        self.out = Path(out_dir)
        (self.out / "figures").mkdir(parents=True, exist_ok=True)
        self.blocks: list[str] = [f"# {title}\n"]

    def section(self, title: str, text: str = "") -> None:
        self.blocks.append(f"\n## {title}\n\n{text}\n" if text else f"\n## {title}\n")

    def text(self, text: str) -> None:
        self.blocks.append(text.rstrip() + "\n")

    def table(self, header: list[str], rows: list[list]) -> None:
        def fmt(v):
            if isinstance(v, float) or isinstance(v, np.floating):
                return f"{float(v):.4g}"
            return str(v)

        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
        self.blocks.append("\n".join(lines) + "\n")

    def figure(self, name: str, fig_or_image, caption: str = "") -> str:
        """Save a matplotlib figure or an RGB uint8 image as ``figures/<name>.png`` and reference it."""
        path = self.out / "figures" / f"{name}.png"
        if hasattr(fig_or_image, "savefig"):
            buf = io.BytesIO()
            fig_or_image.savefig(buf, format="png", dpi=100, bbox_inches="tight")
            import matplotlib.pyplot as plt

            plt.close(fig_or_image)
            _atomic_write(path, buf.getvalue())
        else:
            import cv2

            img = np.asarray(fig_or_image)
            if img.ndim == 3:
                img = img[..., ::-1]  # RGB -> BGR for OpenCV
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
            if not ok:
                raise ValueError(f"figure {name}: cannot encode image of shape {img.shape}")
            _atomic_write(path, buf.tobytes())
        rel = os.path.relpath(path, self.out)
        self.blocks.append(f"![{caption or name}]({rel})\n\n*{caption}*\n" if caption else f"![{name}]({rel})\n")
        return str(path)

    def save(self) -> Path:
        path = self.out / "report.md"
        _atomic_write(path, "\n".join(self.blocks).encode("utf-8"))
        return path
