#!/usr/bin/env python3
"""Runs `depth` (default method) on the real and third-party stacks of a data folder.

Prints a Markdown table per stack: frames, size, the unreliable share, the wall time and the
frame-order note `depth` printed (a stack shot far -> near is reversed). Writes, per stack,
a picture of our final depth (grey, near = bright) beside the all-in-focus image, and, where
the dataset ships a peer's depth for the same stack (focus-stack's for the PCB, VDFF's for
vdff-sim256), beside that too: WORK/<stack>.png.

    scripts/real_stacks.py BIN DATA_DIR WORK_DIR

DATA_DIR holds stacks such as focus-stack-pcb, phone-balls-unaligned, pixel5-metric and
vdff-sim256; those it lacks are skipped. Needs numpy and Pillow.
"""
import os
import subprocess
import sys
import time

import numpy as np
from PIL import Image

STACKS = {
    # name: the peer's depth shipped with the stack (path inside it, crop box or None)
    "focus-stack-pcb": ("reference_outputs/depth_inpainted.png", "right-half"),
    "phone-balls-unaligned": (None, None),
    "pixel5-metric": (None, None),
    "vdff-sim256": ("vdff_result_sim.png", None),
}
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
PANEL_HEIGHT = 360


def grey_depth(depth, n_steps):
    """Focus index (0 = nearest) as 8-bit grey, near = bright."""
    d = np.nan_to_num(depth, nan=n_steps - 1)
    return (255 * (1 - np.clip(d / max(n_steps - 1, 1), 0, 1))).astype(np.uint8)


def panel(img):
    img = img.convert("RGB")
    w, h = img.size
    return img.resize((max(1, round(w * PANEL_HEIGHT / h)), PANEL_HEIGHT))


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    bin_, data, work = sys.argv[1:]
    os.makedirs(work, exist_ok=True)
    print("| stack | frames | size | unreliable | wall s | note |")
    print("|---|---|---|---|---|---|")
    for name, (peer, crop) in STACKS.items():
        stack = os.path.join(data, name)
        if not os.path.isdir(stack):
            continue
        frames = [
            f
            for f in os.listdir(stack)
            if f.lower().endswith(IMAGE_EXT) and f != os.path.basename(peer or "")
        ]
        out = os.path.join(work, name)
        t0 = time.monotonic()
        run = subprocess.run(
            [bin_, "depth", stack, "--out", out, "--force"],
            capture_output=True,
            text=True,
        )
        wall = time.monotonic() - t0
        if run.returncode != 0:
            print(f"| {name} | {len(frames)} | – | – | – | depth failed: {run.stderr.strip()} |")
            continue
        # The order `depth` assumed: the reversal where it made one, else its order rule.
        lines = [line.strip() for line in (run.stdout + run.stderr).splitlines()]
        notes = [l for l in lines if "revers" in l.lower()] or [
            l for l in lines if l.startswith("assumed") and "order" in l.lower()
        ]
        unreliable = np.array(Image.open(os.path.join(out, "unreliable.png"))) > 0
        depth = np.array(Image.open(os.path.join(out, "focus_index.tiff")), dtype=np.float32)
        h, w = depth.shape
        note = (notes[0] if notes else "").replace("|", "/")
        print(f"| {name} | {len(frames)} | {w}x{h} | {unreliable.mean() * 100:.1f} % | {wall:.2f} | {note} |")
        n_steps = max(2, len(frames))
        panels = [
            panel(Image.open(os.path.join(out, "all_in_focus.png"))),
            panel(Image.fromarray(grey_depth(depth, n_steps))),
        ]
        if peer:
            theirs = Image.open(os.path.join(stack, peer))
            if crop == "right-half":
                theirs = theirs.crop((theirs.width // 2, 0, theirs.width, theirs.height))
            panels.append(panel(theirs))
        sheet = Image.new("RGB", (sum(p.width for p in panels) + 8 * (len(panels) - 1), PANEL_HEIGHT), "white")
        x = 0
        for p in panels:
            sheet.paste(p, (x, 0))
            x += p.width + 8
        sheet.save(os.path.join(work, f"{name}.png"))


if __name__ == "__main__":
    main()
