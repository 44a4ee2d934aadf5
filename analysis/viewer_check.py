"""Open a recording in a real (headless) Rerun viewer and report what it shows.

    python -m analysis.viewer_check outputs/<run>/recording.rrd [--out DIR] [--time N]

Spawns ``rerun --headless`` (Rerun's own viewer, rendering with whatever Vulkan adapter there is: a
GPU, or Mesa's lavapipe on a CPU machine, Debian package ``mesa-vulkan-drivers``), opens the
recording, waits until it has loaded, moves the time cursor to the end of its longest sequence
timeline (or ``--timeline`` / ``--time``), and saves a screenshot of the whole viewer and one of every view of the
stored blueprint. Writes ``report.json`` in ``--out``: the viewer's version, the recording's
timelines, every view (class, name, origin, and what it reported as failing to show) and the
screenshot files. Exits 1 if a view reports an error, 2 if no viewer could start (no graphics
adapter).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

NO_ADAPTER = 2


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "view"


def _settled_screenshot(viewer, view_id: str | None = None, wait: float = 0.5, tries: int = 20) -> bytes:
    """A screenshot once two in a row are the same: the viewer fetches a recording's chunks as
    it needs them, so the first frames after a change of time or tab can still miss data."""
    last = viewer.take_screenshot(view_id)
    for _ in range(tries):
        time.sleep(wait)
        png = viewer.take_screenshot(view_id)
        if png == last:
            break
        last = png
    return last


def _show_tab(viewer, store_id: str, blueprint: dict, view_id: str) -> None:
    """Make ``view_id`` the active tab of the tab container holding it (a view in a hidden tab is
    not drawn, so it cannot be captured)."""
    for archetypes in blueprint.values():
        c = archetypes.get("ContainerBlueprint")
        if c and c.get("container_kind") == "Tabs" and f"view/{view_id}" in [x.lstrip("/") for x in c.get("contents", [])]:
            c["active_tab"] = f"/view/{view_id}"
            viewer.set_blueprint(blueprint, store_id=store_id)
            return


def check_recording(rrd: str | Path, out_dir: str | Path, time_step: int | None = None, timeline: str | None = None,
                    port: int = 9877, load_timeout: float = 60.0, only: list[str] | None = None) -> dict:
    """Open ``rrd`` in a headless viewer; screenshots and ``report.json`` go to ``out_dir``.

    ``timeline``: the timeline to move on (default: the sequence timeline with the longest span:
    env_steps for training recordings, plan_step for evaluation ones); ``time_step``: where on it
    (default: its end); ``only``: screenshot just these views, by name (a software renderer takes
    seconds per view)."""
    from rerun.experimental import ViewerClient

    rrd, out = Path(rrd).resolve(), Path(out_dir)
    if not rrd.is_file():
        raise FileNotFoundError(f"no recording at {rrd}")
    out.mkdir(parents=True, exist_ok=True)
    viewer = ViewerClient.spawn(headless=True, port=port, hide_welcome_screen=True)
    try:
        viewer.open(str(rrd))
        deadline = time.monotonic() + load_timeout
        while True:
            state = viewer.get_state()
            rec = next((r for r in state.recordings if r.store_id == state.active_recording), None)
            if not state.loading and rec is not None and rec.timelines:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"the viewer had not loaded {rrd} after {load_timeout} s: still loading {state.loading}")
            time.sleep(0.25)
        sequences = [t for t in rec.timelines if t.time_type == "sequence" and t.end is not None]
        longest = max(sequences, key=lambda t: t.end - (t.start or 0), default=None)
        chosen = next((t for t in sequences if t.name == timeline), None) if timeline else longest
        if timeline and chosen is None:
            raise ValueError(f"the recording has no sequence timeline {timeline!r}: it has {[t.name for t in sequences]}")
        at = None if chosen is None else (chosen.end if time_step is None else int(time_step))
        if chosen is not None:
            viewer.set_time(chosen.name, sequence=at, play_state="paused")
        state = viewer.get_state()  # the views as shown at that time
        shots = {"viewer": "viewer.png"}
        (out / "viewer.png").write_bytes(_settled_screenshot(viewer))
        views = []
        blueprint = viewer.get_blueprint(store_id=rec.store_id).blueprint
        names = {v.name for v in state.views}
        missing = sorted(set(only or ()) - names)
        if missing:
            raise ValueError(f"the blueprint has no view named {missing}: it has {sorted(names)}")
        for v in sorted(state.views, key=lambda v: v.name):
            if only is not None and v.name not in only:
                views.append({"name": v.name, "class": v.view_class, "origin": v.origin, "visible": v.visible, "reports": []})
                continue
            _show_tab(viewer, rec.store_id, blueprint, v.view_id)
            name = f"view_{_safe(v.name)}.png"
            (out / name).write_bytes(_settled_screenshot(viewer, v.view_id))
            shots[v.name] = name
            views.append({"name": v.name, "class": v.view_class, "origin": v.origin, "visible": v.visible,
                          "reports": [{"severity": r.severity, "summary": r.summary, "details": r.details} for r in v.reports]})
        report = {
            "recording": str(rrd), "viewer_version": state.viewer_version, "store_id": rec.store_id,
            "timelines": [{"name": t.name, "type": t.time_type, "start": t.start, "end": t.end} for t in rec.timelines],
            "time_cursor": None if chosen is None else {"timeline": chosen.name, "time": at},
            "views": views, "screenshots": shots,
            "errors": [f"{v['name']}: {r['summary']}" for v in views for r in v["reports"] if r["severity"] == "error"],
        }
    finally:
        viewer.quit()
    (out / "report.json").write_text(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", help="an .rrd file")
    ap.add_argument("--out", default=None, help="folder for the screenshots and report.json (default: <recording>_viewer/)")
    ap.add_argument("--timeline", default=None, help="timeline to move the cursor on (default: the longest sequence timeline)")
    ap.add_argument("--time", type=int, default=None, help="time on that timeline (default: its end)")
    ap.add_argument("--views", nargs="+", default=None, help="screenshot only these views (names; default: all)")
    ap.add_argument("--port", type=int, default=9877)
    args = ap.parse_args(argv)
    out = args.out or str(Path(args.recording).with_suffix("")) + "_viewer"
    try:
        report = check_recording(args.recording, out, args.time, args.timeline, args.port, only=args.views)
    except (RuntimeError, ConnectionError) as e:  # the viewer could not start or died: no graphics adapter, most often
        print(f"viewer_check: the headless viewer failed ({e}). It needs a Vulkan adapter: a GPU driver, or Mesa's "
              "lavapipe on a CPU machine (Debian: apt-get install mesa-vulkan-drivers).", file=sys.stderr)
        return NO_ADAPTER
    for v in report["views"]:
        status = "; ".join(f"{r['severity']}: {r['summary']}" for r in v["reports"]) or "ok"
        print(f"{v['class']:>10}  {v['name']:<24} {status}")
    print(f"screenshots and report.json in {out}")
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
