"""`monocap bench view`: what the report's 3D view costs: the page's size, part by part, and the time from
opening it to the view being ready (body parsed, scene sorted, first frame drawn) in headless Chromium
(SwiftShader's CPU WebGL: a machine with a GPU is faster), the median of ``repeat`` loads."""

import json
import statistics
import time
from pathlib import Path

from monocap.errors import MonocapError


def view_sizes(page: Path) -> dict:
    """Bytes of the page and of its 3D view's parts (the scripts, the body's GLB, the frames, the scene, the
    rest of the view's data), read back from the page itself."""
    from monocap.export.view import BEGIN, END, read_view_data

    text = Path(page).read_text(encoding="utf-8")
    if BEGIN not in text:
        raise MonocapError(f"{page}: no 3D view (`monocap view RUN_DIR` adds one)")
    block = text[text.index(BEGIN) : text.index(END)]
    data = read_view_data(block)
    scripts = sum(len(s.split("</script>")[0]) for s in block.split("<script>")[1:])
    parts = {
        "glb": len(data["glb"] or ""),
        "images": sum(len(j) for j in data["images"]["jpeg"]),
        "scene": len(data["scene"] or ""),
    }
    parts["other_data"] = len(json.dumps(data, separators=(",", ":"))) - sum(parts.values())
    return {
        "page_mb": round(len(text.encode()) / 1e6, 2),
        "view_mb": round(len(block.encode()) / 1e6, 2),
        "scripts_mb": round(scripts / 1e6, 2),
        **{f"{k}_mb": round(v / 1e6, 2) for k, v in parts.items()},
        "frames": data["frames"],
        "images": len(data["images"]["jpeg"]),
    }


def benchmark_view(run_dir: Path, repeat: int = 3) -> dict:
    """Sizes and load times of ``run_dir``'s report (or view.html)."""
    from monocap.evaluate.browser import Browser

    run_dir = Path(run_dir)
    page = run_dir / "report.html" if (run_dir / "report.html").is_file() else run_dir / "view.html"
    report = {"page": str(page), **view_sizes(page)}
    loads, readies = [], []
    for _ in range(repeat):
        with Browser() as browser:
            t0 = time.perf_counter()
            loads.append(browser.open(page))
            browser.wait_for("document.querySelector('section.monocap-view').dataset.ready", timeout=300, every=0.02)
            readies.append(time.perf_counter() - t0)
            errors = [m for m in browser.console if m.startswith(("console.error", "uncaught", "log.error"))]
            if errors:
                raise MonocapError(f"{page}: the page logged errors: {errors[:3]}")
    report["load_event_s"] = round(statistics.median(loads), 2)
    report["view_ready_s"] = round(statistics.median(readies), 2)
    report["view_ready_all_s"] = [round(r, 2) for r in readies]
    return report
