"""report.html: the evaluation report a person browses, one self-contained page beside report.md.

Built only from a report folder's files (metrics.json, error_cdf.png, per_joint_error.png, overlays/) and what
the caller passes (the figures' names, the paper's figures, the demo's headline table and calibration checks):
the headline table against the paper and the baseline, per-recording rows sortable by any column (worst joint
error first), each recording's overlays one click away, the error CDF and per-joint plots, the camera-pose and
calibration/label checks. Plots are embedded as data URIs; overlays are embedded as they are (PNG/JPEG) inside
closed ``<details>`` with ``loading="lazy"`` (decoded when opened) until their total passes ``embed_bytes``, the
rest linked as the files beside the page. Inline CSS and JS, nothing fetched from a network.

The page's script marks ``<html>``: ``data-ready="1"`` once the tables are wired, ``data-js-error`` on any
script error, and after load ``data-images-ok`` / ``data-images-broken`` counts of the shown images that
decoded (``#open-all`` in the address opens every overlay first); tests read these from the rendered DOM.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from pathlib import Path

from armsight.labeler.dataset import atomic_file

PAPER_COLUMNS = {"full": "paper: full training (UR)", "transfer": "paper: transfer (iiwa)"}
EMBED_BYTES = 16 * 2**20          # overlays embedded up to this many bytes in total, the rest linked
IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
# (title, where in metrics.json): each block has across_recordings and per_recording
BLOCKS = (("stage 1 (network at the input size)", ()),
          ("pipeline: network keypoints", ("pipeline", "network")),
          ("pipeline: kinematic fit (what predict writes)", ("pipeline", "kinematic_fit")),
          ("fixed camera, image only", ("pipeline", "fixed_camera")),
          ("with joint readings", ("with_joint_readings",)),
          ("with joint readings, PnP", ("pipeline", "with_joint_readings_pnp")),
          ("with joint readings, one pose per recording", ("pipeline", "with_joint_readings_recording")),
          ("with joint readings, one pose per recording aligned to the masks",
           ("pipeline", "with_joint_readings_silhouette")))
RECORDING_COLUMNS = (("joint median (cm)", "joint_error_median_cm"), ("base median (cm)", "base_error_median_cm"),
                     ("mask IoU", "mask_iou"), ("robot type", "type_accuracy"), ("ADD AUC (0-10 cm)", "add_auc_0_10cm"),
                     ("2D keypoint median (px)", "keypoint_error_median_px"))
# pipeline blocks whose joint median the per-recording table shows beside stage 1's
RECORDING_BLOCKS = (("kinematic fit", ("pipeline", "kinematic_fit")), ("with readings", ("with_joint_readings",)),
                    ("readings, pose aligned to masks", ("pipeline", "with_joint_readings_silhouette")))
HEADLINE_FIGURES = ("mask_iou", "mask_pixel_accuracy", "type_accuracy", "joint_error_median_cm", "base_error_median_cm",
                    "add_auc_0_10cm", "keypoint_error_median_px")
LEGEND = ("true joints green crosses, predicted red circles (linked), base magenta (true cross, predicted circle), "
          "predicted mask tinted blue, the true mask outlined in green; the caption gives the image's mask IoU "
          "against the label")

CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1500px;
padding:16px 24px;color:#1d2430;background:#fff}
h1{font-size:22px;margin:4px 0 6px}h2{font-size:17px;margin:26px 0 8px;border-bottom:1px solid #dde2ea;
padding-bottom:3px}p.meta{color:#4a5566;margin:4px 0}
table{border-collapse:collapse;margin:6px 0 10px;font-size:13px}
th,td{border:1px solid #dde2ea;padding:3px 7px;vertical-align:top}th{background:#f1f4f8;text-align:left}
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}td.paper{background:#fbf6e9}
.wide{overflow-x:auto;max-width:100%}tbody th{min-width:11em;max-width:24em;font-weight:600}
tbody tr:nth-child(even){background:#fafbfd}small.ci{display:block;color:#7a8596;font-size:11px}
table.sortable th{cursor:pointer;user-select:none}table.sortable th::after{content:" \\2195";color:#aab3c0}
table.sortable th[aria-sort=ascending]::after{content:" \\25B2";color:#1d2430}
table.sortable th[aria-sort=descending]::after{content:" \\25BC";color:#1d2430}
.plots{display:flex;flex-wrap:wrap;gap:16px}.plots figure{margin:0;flex:1 1 520px;max-width:760px}
.plots img{width:100%;
border:1px solid #dde2ea}figcaption{color:#4a5566;font-size:12px}
details{border:1px solid #dde2ea;border-radius:4px;margin:6px 0;padding:4px 10px}
details[open]{background:#fafbfd}summary{cursor:pointer;font-weight:600}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(290px,1fr));gap:12px;margin:8px 0}
.grid figure{margin:0}.grid img{width:100%;height:auto;border:1px solid #ccd3dd;background:#eee}
"""

SCRIPT = """
(function () {
  var root = document.documentElement;
  function key(row, i) {
    var c = row.children[i], v = c ? c.getAttribute('data-v') : null;
    if (v === null) { return c ? c.textContent.trim().toLowerCase() : ''; }
    return v === '' ? null : parseFloat(v);
  }
  function sortBy(th) {
    var table = th.closest('table'), body = table.tBodies[0];
    var i = Array.prototype.indexOf.call(th.parentNode.children, th);
    var desc = th.getAttribute('aria-sort') === 'ascending';
    table.querySelectorAll('th').forEach(function (h) { h.removeAttribute('aria-sort'); });
    th.setAttribute('aria-sort', desc ? 'descending' : 'ascending');
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = key(a, i), y = key(b, i);
      if (x === null || y === null) { return (x === null) - (y === null); }
      var d = x < y ? -1 : (x > y ? 1 : 0);
      return desc ? -d : d;
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  function settled(img) {
    return new Promise(function (done) {
      if (img.complete) { done(img.naturalWidth > 0); return; }
      img.addEventListener('load', function () { done(img.naturalWidth > 0); });
      img.addEventListener('error', function () { done(false); });
    });
  }
  function openFromHash() {
    var id = decodeURIComponent(location.hash.slice(1));
    if (id === 'open-all') {
      Array.prototype.forEach.call(document.images, function (img) { img.loading = 'eager'; });
      document.querySelectorAll('details').forEach(function (d) { d.open = true; });
    } else if (id) {
      var el = document.getElementById(id);
      if (el && el.tagName === 'DETAILS') { el.open = true; }
    }
  }
  document.querySelectorAll('table.sortable th').forEach(function (th) {
    th.addEventListener('click', function () { sortBy(th); });
  });
  window.addEventListener('hashchange', openFromHash);
  openFromHash();
  window.addEventListener('load', function () {
    var shown = Array.prototype.filter.call(document.images, function (img) {
      var d = img.closest('details');
      return !d || d.open;
    });
    Promise.all(shown.map(settled)).then(function (ok) {
      var good = ok.filter(Boolean).length;
      root.setAttribute('data-images-ok', String(good));
      root.setAttribute('data-images-broken', String(ok.length - good));
    });
  });
  root.setAttribute('data-ready', '1');
})();
"""

ERROR_HOOK = ("window.addEventListener('error', function (e) { document.documentElement.setAttribute("
              "'data-js-error', String(e.message || e.type)); });")


def esc(value) -> str:
    """Text as HTML (quotes too)."""
    return html.escape(str(value), quote=True)


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class Figures:
    """Names and number formats of metrics.json's figures (the caller's FIGURES and PERCENT_FIGURES)."""

    def __init__(self, labels: dict[str, str] | None = None, percent=None):
        self.labels = dict(labels or {})
        self.percent = set(percent) if percent is not None else None

    def label(self, key: str) -> str:
        return self.labels.get(key) or key.replace("_", " ")

    def is_percent(self, key: str) -> bool:
        if self.percent is not None:
            return key in self.percent
        return "accuracy" in key or key.startswith("pck_")

    def fmt(self, key: str, value) -> str:
        """A figure as report.md writes it: percent, 3 decimals for IoU and AUC, else by unit; '-' if none."""
        if not _finite(value):
            return "-"
        if self.is_percent(key):
            return f"{100 * value:.1f} %"
        if key.endswith(("_mm", "_px", "_ms")):
            return f"{value:.1f}"
        if key.endswith("_cm"):
            return f"{value:.2f}"
        return f"{value:.3f}"

    def order(self, keys) -> list[str]:
        """``keys`` in the labels' order, unknown ones after."""
        keys = set(keys)
        return [k for k in self.labels if k in keys] + sorted(keys - set(self.labels))


def _dig(metrics: dict, path: tuple[str, ...]):
    block = metrics
    for part in path:
        block = (block or {}).get(part)
    return block


def present_blocks(metrics: dict) -> list[tuple[str, dict]]:
    """(title, block) of every figure block metrics.json holds, stage 1 first."""
    blocks = [(title, _dig(metrics, path)) for title, path in BLOCKS]
    return [(t, b) for t, b in blocks if isinstance(b, dict) and b.get("across_recordings")]


def num_cell(text: str, value=None, cls: str = "n") -> str:
    """A right-aligned cell; ``data-v`` holds the number the sort uses (empty: none, sorted last)."""
    v = f"{value:.6g}" if _finite(value) else ""
    return f'<td class="{cls}" data-v="{v}">{esc(text)}</td>'


def text_cell(value) -> str:
    """A number as a sortable numeric cell, anything else as text."""
    return num_cell(str(value), value) if _finite(value) else f"<td>{esc(value)}</td>"


def ci_cell(figs: Figures, key: str, entry: dict | None, cls: str = "n") -> str:
    """Median with its 95 % interval below it."""
    if not entry or not _finite(entry.get("median")):
        return num_cell("-", None, cls)
    lo, hi = (entry.get("ci95") or [None, None])[:2]
    interval = f'<small class="ci">[{esc(figs.fmt(key, lo))}, {esc(figs.fmt(key, hi))}]</small>' \
        if _finite(lo) and _finite(hi) else ""
    return (f'<td class="{cls}" data-v="{entry["median"]:.6g}">{esc(figs.fmt(key, entry["median"]))}'
            f"{interval}</td>")


def table(head: list[str], rows: list[str], table_id: str = "", sortable: bool = False,
          sorted_col: int | None = None, descending: bool = True) -> str:
    """A table of already rendered ``<tr>`` rows under escaped headers (scrolling sideways rather than squeezing
    its columns); ``sorted_col`` is marked as sorted."""
    cells = []
    for i, h in enumerate(head):
        mark = f' aria-sort="{"descending" if descending else "ascending"}"' if i == sorted_col else ""
        cells.append(f"<th{mark}>{esc(h)}</th>")
    attrs = (f' id="{esc(table_id)}"' if table_id else "") + (' class="sortable"' if sortable else "")
    return (f'<div class="wide"><table{attrs}><thead><tr>{"".join(cells)}</tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table></div>')


def _sources(metrics: dict, paper: dict | None) -> list[tuple[str, dict, dict, object, bool]]:
    """(title, {figure: value}, {figure: {median, ci95}}, ms per image, is the paper's) of every row source:
    the paper's columns, the baseline, each block of metrics.json."""
    across = metrics.get("across_recordings") or {}
    source = (metrics.get("baseline") or {}).get("source", "-")
    rows = [(PAPER_COLUMNS.get(k, f"paper: {k}"), v or {}, {}, (v or {}).get("forward_ms"), True)
            for k, v in (paper or {}).items()]
    rows.append((f"baseline: {source}", {}, across.get("baseline", {}), None, False))
    forward = (metrics.get("forward_ms_per_image") or {}).get("batch_1")
    for title, block in present_blocks(metrics):
        ms = forward if title.startswith("stage 1") else block.get("ms_per_image_median")
        rows.append((title, {}, block["across_recordings"].get("model", {}), ms, False))
    return rows


def _source_cell(figs: Figures, key: str, plain: dict, ci: dict, is_paper: bool) -> str:
    if is_paper:
        return num_cell(figs.fmt(key, plain.get(key)), plain.get(key), "n paper")
    return ci_cell(figs, key, ci.get(key))


def headline_table(metrics: dict, figs: Figures, paper: dict | None) -> str:
    """Table II's shape: one row per source (the paper, the baseline, each block), the headline figures as
    columns, median over recordings with its 95 % interval."""
    sources = _sources(metrics, paper)
    rows = []
    for title, plain, ci, ms, is_paper in sources:
        cells = [f"<th>{esc(title)}</th>"] + [_source_cell(figs, k, plain, ci, is_paper) for k in HEADLINE_FIGURES]
        cells.append(num_cell(figs.fmt("t_ms", ms), ms, "n paper" if is_paper else "n"))
        rows.append(f"<tr>{''.join(cells)}</tr>")
    head = ["source"] + [figs.label(k) for k in HEADLINE_FIGURES] + ["time per image (ms; stage 1: forward, batch 1)"]
    return table(head, rows, "headline")


def figures_table(metrics: dict, figs: Figures, paper: dict | None) -> str:
    """Every figure (rows) of every source (columns): the headline table's full version."""
    sources = _sources(metrics, paper)
    keys = figs.order({k for _, plain, ci, _, _ in sources for k in (*plain, *ci)} - {"forward_ms"})
    rows = [f"<tr><th>{esc(figs.label(k))}</th>"
            + "".join(_source_cell(figs, k, plain, ci, is_paper) for _, plain, ci, _, is_paper in sources) + "</tr>"
            for k in keys]
    return table(["figure"] + [t for t, *_ in sources], rows, "all-figures")


def given_table(headline: tuple[list[str], list[list[str]]]) -> str:
    """The caller's own headline (e.g. the demo's Table II): header and rows of preformatted text."""
    head, rows = headline
    kinds = ["n paper" if str(h).startswith("paper") else "n" for h in head]
    body = ["<tr><th>" + esc(r[0]) + "</th>" + "".join(num_cell(c, None, k) for c, k in zip(r[1:], kinds[1:]))
            + "</tr>" for r in rows]
    return table(list(head), body, "given-headline")


def _by_recording(block: dict | None) -> dict[str, dict]:
    return {r["recording"]: r.get("model", {}) for r in (block or {}).get("per_recording", [])}


def recording_table(metrics: dict, figs: Figures, overlays: dict[str, list]) -> str:
    """One row per recording (worst stage-1 joint median first), sortable by any column; the last cell links
    to the recording's overlays."""
    extra = [(title, _by_recording(_dig(metrics, path))) for title, path in RECORDING_BLOCKS if _dig(metrics, path)]
    recs = sorted(metrics.get("per_recording", []), reverse=True,
                  key=lambda r: _sort_value(r.get("model", {}).get("joint_error_median_cm")))
    names = [r["recording"] for r in metrics.get("per_recording", [])]
    rows = []
    for r in recs:
        model, base = r.get("model", {}), r.get("baseline", {})
        cells = [f"<td>{esc(r['recording'])}</td>", f"<td>{esc(r.get('camera_model', '-'))}</td>",
                 text_cell(r.get("images", "-"))]
        for _, k in RECORDING_COLUMNS:
            cells.append(num_cell(figs.fmt(k, model.get(k)), model.get(k)))
            if k == "joint_error_median_cm":
                cells.append(num_cell(figs.fmt(k, base.get(k)), base.get(k)))
        for _, per in extra:
            v = per.get(r["recording"], {}).get("joint_error_median_cm")
            cells.append(num_cell(figs.fmt("joint_error_median_cm", v), v))
        shown = overlays.get(r["recording"], [])
        link = (f'<a href="#{overlay_anchor(names.index(r["recording"]))}">{len(shown)} overlay'
                f'{"s" if len(shown) != 1 else ""}</a>') if shown else "-"
        cells.append(f'<td data-v="{len(shown)}">{link}</td>')
        rows.append(f'<tr data-recording="{esc(r["recording"])}">{"".join(cells)}</tr>')
    head = ["recording", "camera model", "images"]
    for title, k in RECORDING_COLUMNS:
        head.append(title)
        if k == "joint_error_median_cm":
            head.append("baseline joint median (cm)")
    head += [f"joint median (cm), {title}" for title, _ in extra] + ["overlays"]
    return table(head, rows, "recordings", sortable=True, sorted_col=3)


def _sort_value(v) -> float:
    return v if _finite(v) else -math.inf


def group_table(rows: list[dict], first: list[tuple[str, str]], figs: Figures, table_id: str) -> str:
    """Rows of a grouping (camera model, distance bin): the ``first`` columns, then model / baseline figures."""
    keys = [k for _, k in RECORDING_COLUMNS]
    body = []
    for r in rows:
        cells = [text_cell(r.get(k, "-")) for _, k in first]
        for k in keys:
            m, b = r.get("model", {}).get(k), r.get("baseline", {}).get(k)
            cells.append(num_cell(f"{figs.fmt(k, m)} / {figs.fmt(k, b)}", m))
        body.append(f"<tr>{''.join(cells)}</tr>")
    return table([h for h, _ in first] + [f"{t}: model / baseline" for t, _ in RECORDING_COLUMNS], body, table_id,
                 sortable=True)


def pose_table(metrics: dict) -> str:
    """Per recording, the camera pose fitted to all its frames against the truth: with the joint readings
    (keypoints, then aligned to the masks) and image only (the fixed camera's shared base); '' if none."""
    pipe = metrics.get("pipeline") or {}
    parts = [(k, pipe.get(k)) for k in ("with_joint_readings_recording", "with_joint_readings_silhouette",
                                        "fixed_camera") if (pipe.get(k) or {}).get("recording_poses")]
    if not parts:
        return ""
    poses = {k: {p["recording"]: p for p in b["recording_poses"]} for k, b in parts}
    names = list(dict.fromkeys(n for per in poses.values() for n in per))
    head, rows = ["recording"], []
    titles = {"with_joint_readings_recording": "readings, keypoint fit",
              "with_joint_readings_silhouette": "readings, aligned to the masks", "fixed_camera": "image only"}
    for k, _ in parts:
        if k == "fixed_camera":
            head += [f"{titles[k]}: base error (cm)", f"{titles[k]}: type"]
        else:
            head += [f"{titles[k]}: translation (cm)", f"{titles[k]}: rotation (deg)", f"{titles[k]}: verdict"]
    for name in names:
        cells = [f"<td>{esc(name)}</td>"]
        for k, _ in parts:
            p = poses[k].get(name, {})
            if k == "fixed_camera":
                cells += [num_cell(_fixed(p.get("base_error_cm")), p.get("base_error_cm")),
                          f"<td>{esc(p.get('robot', '-'))} ({'right' if p.get('type_correct') else 'wrong'})</td>"]
            else:
                cells += [num_cell(_fixed(p.get("translation_error_cm")), p.get("translation_error_cm")),
                          num_cell(_fixed(p.get("rotation_error_deg")), p.get("rotation_error_deg")),
                          f"<td>{esc(_verdict(p))}</td>"]
        rows.append(f"<tr>{''.join(cells)}</tr>")
    return table(head, rows, "camera-poses", sortable=True)


def _fixed(v, digits: int = 2) -> str:
    return f"{v:.{digits}f}" if _finite(v) else "-"


def _verdict(pose: dict) -> str:
    if not pose:
        return "-"
    if not pose.get("ok"):
        return f"failed: {pose.get('reason') or 'no fit'}"
    if "silhouette_kept" in pose:
        return f"{'kept' if pose['silhouette_kept'] else 'not kept'} (IoU {_fixed(pose.get('iou_after'), 3)})"
    return str(pose.get("verdict") or "ok")


def calibration_table(calibration: dict) -> str:
    """The demo's checks per recording: its calibration against the truth and its labels against the truth."""
    head = ["recording", "camera", "calibration error (mm)", "calibration error (deg)", "verdict",
            "label mask IoU mean (min)", "joint label error max (mm)", "base label error max (mm)",
            "joints visible / occluded / out of frame"]
    rows = []
    for name, c in calibration.items():
        lt = c.get("labels_vs_truth") or {}
        iou = f"{_fixed(lt.get('mask_iou_mean'), 4)} ({_fixed(lt.get('mask_iou_min'), 4)})"
        counts = " / ".join(str(lt.get(k, "-")) for k in ("joints_visible", "joints_occluded", "joints_out_of_frame"))
        rows.append(f"<tr><td>{esc(name)}</td><td>{esc(c.get('camera', '-'))}</td>"
                    + num_cell(_fixed(c.get("error_mm")), c.get("error_mm"))
                    + num_cell(_fixed(c.get("error_deg"), 4), c.get("error_deg"))
                    + f"<td>{esc(c.get('verdict') or '-')}</td>" + num_cell(iou, lt.get("mask_iou_mean"))
                    + num_cell(_fixed(lt.get("joint_error_max_mm")), lt.get("joint_error_max_mm"))
                    + num_cell(_fixed(lt.get("base_error_max_mm")), lt.get("base_error_max_mm"))
                    + num_cell(counts, lt.get("joints_visible")) + "</tr>")
    return table(head, rows, "calibration", sortable=True)


def overlay_anchor(k: int) -> str:
    return f"overlays-{k}"


def overlays_by_recording(folder: Path, metrics: dict) -> dict[str, list[tuple[Path, dict]]]:
    """Overlay files (``NNNNN_ID.png``, NNNNN the image's index in per_image) per recording, with the image's
    row of per_image; files that match no row go under ''."""
    per_image = metrics.get("per_image") or []
    out: dict[str, list] = {}
    files = sorted(p for p in (folder / "overlays").glob("*") if p.suffix.lower() in IMAGE_TYPES)
    for path in files:
        index, _, rest = path.stem.partition("_")
        row = per_image[int(index)] if index.isdigit() and int(index) < len(per_image) else None
        if row is None or str(row.get("id", "")).replace("/", "_") != rest:
            row = None
        out.setdefault(row["recording"] if row else "", []).append((path, row or {}))
    return out


class Images:
    """Image sources for the page: data URIs while the running total of embedded bytes allows, else links."""

    def __init__(self, page_dir: Path, embed_bytes: int = EMBED_BYTES):
        self.page_dir, self.left, self.linked = page_dir, embed_bytes, 0

    def src(self, path: Path, always: bool = False) -> str:
        size = path.stat().st_size
        if always or size <= self.left:
            self.left -= 0 if always else size
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            return f"data:{IMAGE_TYPES[path.suffix.lower()]};base64,{data}"
        self.linked += 1
        return Path(os.path.relpath(path, self.page_dir)).as_posix()


def _caption(path: Path, row: dict, figs: Figures) -> str:
    """The overlay's image id and, where per_image has its row, its ADD, mask IoU and base error."""
    if not row:
        return path.stem
    return (f"{row.get('id')} · ADD {figs.fmt('x_mm', row.get('add_mm'))} mm · mask IoU "
            f"{figs.fmt('mask_iou', row.get('mask_iou'))} · base {figs.fmt('x_cm', row.get('base_error_cm'))} cm")


def overlay_section(metrics: dict, figs: Figures, overlays: dict[str, list], images: Images) -> str:
    """One closed ``<details>`` per recording with its overlays (lazy: decoded when opened), in per_recording's
    order (its anchors are what the recording table links to), overlays of no listed recording last."""
    joint = {r["recording"]: r.get("model", {}).get("joint_error_median_cm") for r in metrics.get("per_recording", [])}
    names = list(joint) + [n for n in overlays if n not in joint and n] + [""]
    parts = []
    for k, name in enumerate(names):
        shown = overlays.get(name, [])
        if not shown:
            continue
        figures = "".join(f'<figure><img loading="lazy" alt="{esc(path.name)}" src="{esc(images.src(path))}">'
                          f"<figcaption>{esc(_caption(path, row, figs))}</figcaption></figure>" for path, row in shown)
        summary = f"{name or 'overlays of no listed recording'}: {len(shown)} overlay{'s' if len(shown) != 1 else ''}"
        if name in joint:
            summary += f", joint median {figs.fmt('joint_error_median_cm', joint[name])} cm"
        parts.append(f'<details id="{overlay_anchor(k)}"><summary>{esc(summary)}</summary>'
                     f'<div class="grid">{figures}</div></details>')
    return "".join(parts)


def plot_section(folder: Path, images: Images) -> str:
    """The error CDF and the per-joint errors, embedded."""
    out = []
    for name, caption in (("error_cdf.png", "Cumulative error: ADD per image, every joint, the base (the ADD AUC "
                                            "is the area over 0-10 cm)"),
                          ("per_joint_error.png", "Joint error per joint (cm): median and mean, per robot")):
        if (folder / name).is_file():
            out.append(f'<figure><img alt="{esc(name)}" src="{esc(images.src(folder / name, always=True))}">'
                       f"<figcaption>{esc(caption)}</figcaption></figure>")
    return f'<div class="plots">{"".join(out)}</div>' if out else "<p>No plots in the report folder.</p>"


def meta_lines(metrics: dict) -> list[str]:
    """What was evaluated: run, datasets, images, protocol, baseline."""
    detail = metrics.get("protocol_detail") or {}
    size = metrics.get("input_size") or ["?", "?"]
    base = metrics.get("baseline") or {}
    lines = [f"run {metrics.get('run', '-')}; dataset(s) {', '.join(map(str, metrics.get('datasets', []))) or '-'}; "
             f"{metrics.get('images', '-')} images at input {size[0]}x{size[1]} on {metrics.get('device', '-')}"
             f" ({metrics.get('arch', '-')} arch)",
             f"Protocol: {metrics.get('protocol', 'unknown')}. Evaluated recordings: "
             f"{', '.join(detail.get('evaluated_recordings', [])) or '-'}."
             + (f" Of them the run trained on: {', '.join(detail['training_recordings_evaluated'])}."
                if detail.get("training_recordings_evaluated") else "")
             + (f" Data: {metrics['data_source']}." if metrics.get("data_source") else ""),
             f"Baseline: {base.get('source', '-')}: the same mean joints, base and mask and the majority type "
             f"({base.get('majority_robot', '-')}) for every image, scored by the same code."]
    return lines


def html_report(folder: Path, page_dir: Path, title: str | None = None, labels: dict | None = None, percent=None,
                paper: dict | None = None, headline: tuple | None = None, calibration: dict | None = None,
                embed_bytes: int = EMBED_BYTES) -> str:
    """The page for report folder ``folder`` (read: metrics.json, plots, overlays/), to be written into
    ``page_dir`` (linked overlays are relative to it). ``paper``: {"full"|"transfer"|name: {figure: value}},
    else metrics.json's "paper" if it has one; ``headline``: (header, rows of text) shown first (the demo's
    Table II); ``calibration``: the demo's per-recording calibration and label checks."""
    folder = Path(folder)
    metrics = json.loads((folder / "metrics.json").read_text())
    figs = Figures(labels, percent)
    paper = paper if paper is not None else metrics.get("paper")
    images = Images(Path(page_dir), embed_bytes)
    overlays = overlays_by_recording(folder, metrics)
    across = metrics.get("across_recordings") or {}
    body = [f"<h1>{esc(title or 'armsight evaluation')}</h1>"]
    body += [f'<p class="meta">{esc(line)}</p>' for line in meta_lines(metrics)]
    if headline:
        body += ["<h2>Headline</h2>", given_table(headline)]
    body += [f"<h2>Across recordings ({esc(across.get('recordings', '-'))} recordings)</h2>",
             '<p class="meta">Median over recordings of each recording\'s figure, 95 % bootstrap interval below '
             f"({esc(across.get('resamples', '-'))} resamples); the paper's columns are its Table II. Stage 1 is "
             "the network at the input size (the validation figures); the pipeline rows are at full resolution, "
             "their mask and type the pipeline's.</p>", headline_table(metrics, figs, paper),
             "<details><summary>Every figure</summary>" + figures_table(metrics, figs, paper) + "</details>",
             "<h2>Per recording</h2>", '<p class="meta">Click a header to sort; worst joint median first. '
             "The last column opens the recording's overlays.</p>", recording_table(metrics, figs, overlays)]
    if metrics.get("by_camera_model"):
        body += ["<h2>Per camera model (images pooled)</h2>",
                 group_table(metrics["by_camera_model"], [("camera model", "camera_model"),
                                                          ("recordings", "recordings"), ("images", "images")],
                             figs, "by-camera")]
    if metrics.get("by_distance_bin"):
        body += ["<h2>Per distance bin (true base distance; images pooled)</h2>",
                 group_table(metrics["by_distance_bin"], [("base distance", "distance_bin"), ("images", "images")],
                             figs, "by-distance")]
    body += ["<h2>Error distribution and per-joint errors</h2>", plot_section(folder, images)]
    if calibration:
        body += ["<h2>Calibration and label checks</h2>", '<p class="meta">Each recording\'s hand-eye calibration '
                 "from its own capture against the simulation's truth, and the labels made with it against the "
                 "true labels.</p>", calibration_table(calibration)]
    poses = pose_table(metrics)
    if poses:
        body += ["<h2>Camera pose per recording, against the truth</h2>", poses]
    ov = overlay_section(metrics, figs, overlays, images)
    body += ["<h2>Overlays</h2>", f'<p class="meta">{esc(LEGEND)}.'
             + (f" {images.linked} overlay(s) linked as files beside this page (over the embedding budget)."
                if images.linked else "") + "</p>", ov or "<p>No overlays in the report folder.</p>"]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{esc(title or 'armsight evaluation')}</title>"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<script>{ERROR_HOOK}</script><style>{CSS}</style></head>\n<body>\n" + "\n".join(body)
            + f"\n<script>{SCRIPT}</script>\n</body></html>\n")


def write_html_report(path: Path, folder: Path | None = None, **options) -> Path:
    """Write report.html at ``path`` (atomically) for the report folder ``folder`` (default: the page's own
    folder); ``options`` as :func:`html_report`. Returns ``path``."""
    path = Path(path)
    page = html_report(Path(folder) if folder else path.parent, path.parent, **options)
    with atomic_file(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path
