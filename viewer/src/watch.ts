// The Watch layer (dmpano view BUNDLE --events EVENTS_DIR): a later video's events over the
// bundle's panorama. Its object events play as sprites on the watched video's own timeline
// (frames 0 .. frames - 1 at its fps: the Dynamic clock given another Playback); its
// changes of the scene are outlined in red along the cylinder's rows and columns; and an
// Events panel lists every event, one button each, which sets the clock to the event's
// first frame and turns the view to it. The Bundle layer is the bundle's own objects.

import type { Viewer } from '@photo-sphere-viewer/core';
import type { MarkersPlugin } from '@photo-sphere-viewer/markers-plugin';

import type { Dynamic, Playback } from './dynamic';
import {
  type Manifest,
  type Rect,
  type Spherical,
  type TrackFrame,
  type XY,
  bundleFile,
  fromPsvYaw,
  panoToSpherical,
  removeMarker,
} from './model';

export interface WatchEvent {
  id: number;
  kind: 'object' | 'change';
  first_frame: number;
  last_frame: number;
  first_s: number;
  last_s: number;
  /** false: the video ended while it was still there */
  ended: boolean;
  /** panorama pixels, contiguous across the seam (x0 may be < 0, x1 >= width) */
  panorama_rect: Rect;
  points: { frame: number; panorama: XY }[];
  frames: TrackFrame[];
}

/** The events.json the site serves (dmpano.view.events.viewer_events). */
export interface WatchDoc {
  format: string;
  version: number;
  video: string;
  fps: number;
  frames: number;
  panorama: { width: number; height: number };
  change_map: string | null;
  events: WatchEvent[];
}

export type Layer = 'watch' | 'bundle';

const DEG = 180 / Math.PI;
/** an outline's rows are drawn as chords of about this many degrees of yaw */
const OUTLINE_STEP_DEG = 1;
const CHANGE_STYLE = { fill: 'rgba(255, 40, 40, 0.08)', stroke: 'rgb(255, 48, 48)', strokeWidth: '2px' };
/** a change that is there at the clock's time */
const CHANGE_NOW_STYLE = { fill: 'rgba(255, 40, 40, 0.22)', stroke: 'rgb(255, 48, 48)', strokeWidth: '4px' };

function finite(...v: unknown[]): boolean {
  return v.every((x) => typeof x === 'number' && Number.isFinite(x));
}

/** Points along a panorama rectangle's outline, clockwise from its top-left corner. Its
 * top and bottom are rows of the cylinder, circles of latitude that the view shows
 * curved: straight lines between the four corners would cut across, so each is sampled
 * every OUTLINE_STEP_DEG of yaw; its sides are columns, meridians, straight on screen.
 * A rectangle across the seam (x0 < 0 or x1 >= width) needs nothing more: each point's
 * yaw wraps on its own, and the polygon joins its points the short way round. */
export function rectOutline(m: Manifest, r: Rect): Spherical[] {
  const [x0, y0, x1, y1] = r;
  const p = m.panorama;
  const pxPerDeg = p.wraps ? p.width / 360 : p.focal_px / DEG;
  const n = Math.max(1, Math.ceil((x1 - x0) / (pxPerDeg * OUTLINE_STEP_DEG)));
  const top: Spherical[] = [];
  const bottom: Spherical[] = [];
  for (let i = 0; i <= n; i++) {
    const x = x0 + ((x1 - x0) * i) / n;
    top.push(panoToSpherical(m, x, y0));
    bottom.push(panoToSpherical(m, x, y1));
  }
  return [...top, ...bottom.reverse()];
}

/** Seconds as the list shows them. */
function secs(s: number): string {
  return s.toFixed(2);
}

/** The event's line in the list: kind, #id, its time span. */
export function eventText(e: WatchEvent): string {
  return `${e.kind} #${e.id}, ${secs(e.first_s)}–${secs(e.last_s)} s${e.ended ? '' : ', still there at the end'}`;
}

/** Whether ``e`` is one the viewer can show (events.json was checked by dmpano view; an
 * exported copy may have been edited since). */
function usable(e: WatchEvent): boolean {
  const r = e?.panorama_rect;
  return (
    !!e &&
    (e.kind === 'object' || e.kind === 'change') &&
    finite(e.id, e.first_frame, e.last_frame, e.first_s, e.last_s) &&
    Array.isArray(r) &&
    r.length === 4 &&
    finite(...r) &&
    r[2] >= r[0] &&
    r[3] >= r[1]
  );
}

/** The panorama pixel an event is at: its rectangle's centre (or its first point). */
export function eventPlace(e: WatchEvent): XY {
  const [x0, y0, x1, y1] = e.panorama_rect;
  if (finite(x0, y0, x1, y1)) return [(x0 + x1) / 2, (y0 + y1) / 2];
  const p = e.points?.[0]?.panorama;
  return p && finite(...p) ? p : (e.frames[0]?.panorama_xy ?? [0, 0]);
}

/** The watch's object events as a Playback on the watched video's timeline. */
export function watchPlayback(doc: WatchDoc, base: string, manifest: Manifest): Playback {
  const objects = doc.events.filter((e) => e.kind === 'object' && Array.isArray(e.frames));
  // the crops are every crop_every frames (2 by default): the sprite holds across those
  const gaps = objects.flatMap((e) => {
    const idx = e.frames.map((f) => f.index).sort((a, b) => a - b);
    return idx.slice(1).map((v, i) => v - idx[i]).filter((d) => d > 0);
  });
  const fps = doc.fps;
  const at = (t: number) => `frame ${Math.floor(t)}, ${secs(Math.floor(t) / fps)} s`;
  return {
    base,
    manifest,
    tracks: objects.map((e) => ({ id: e.id, frames: e.frames })),
    fps,
    step: gaps.length ? Math.min(...gaps) : 1,
    range: [0, Math.max(0, doc.frames - 1)],
    name: 'Time of the watched video',
    label: at,
    valueText: (t) => `${at(t)} of the watched video`,
  };
}

export interface ChangeMarkerState {
  id: number;
  rect: Rect;
  /** the polygon as the markers plugin holds it: [bundle yaw, pitch] in degrees */
  points: [number, number][];
  /** whether the change is there at the clock's time */
  now: boolean;
  /** its box on the page, when drawn (null: out of view) */
  screen: { left: number; top: number; right: number; bottom: number } | null;
}

export class WatchLayer {
  private doc: WatchDoc | null = null;
  private base = '';
  private bundle = '';
  private manifest: Manifest | null = null;
  private layer: Layer | null = null;
  private readonly buttons = new Map<number, HTMLButtonElement>();
  private readonly layerButtons = new Map<Layer, HTMLButtonElement>();
  private nowIds = new Set<number>();
  private selected: number | null = null;
  private aimed: Spherical | null = null;

  constructor(
    private readonly viewer: Viewer,
    private readonly markers: MarkersPlugin,
    private readonly dynamic: Dynamic,
    private readonly panel: HTMLElement,
    private readonly log: (e: Record<string, unknown>) => void,
  ) {
    dynamic.onTime((t) => this.timeChanged(t));
  }

  /** The panorama shown now and its watch (null: none, the bundle's objects play). */
  setPanorama(bundle: string, manifest: Manifest, doc: WatchDoc | null, base: string, layer: Layer = 'watch'): void {
    this.removeOutlines();
    this.bundle = bundle;
    this.manifest = manifest;
    this.doc = doc ? { ...doc, events: (doc.events ?? []).filter(usable) } : null;
    this.base = base;
    this.selected = null;
    this.aimed = null;
    this.layer = null;
    if (!this.doc) {
      this.panel.hidden = true;
      this.panel.replaceChildren();
      this.dynamic.setPanorama(bundle, manifest);
      return;
    }
    this.render();
    this.setLayer(layer);
  }

  /** Show the watch's events, or the bundle's own objects. */
  setLayer(layer: Layer): void {
    if (!this.doc || !this.manifest || layer === this.layer) return;
    this.layer = layer;
    for (const [l, b] of this.layerButtons) b.setAttribute('aria-pressed', String(l === layer));
    this.removeOutlines();
    if (layer === 'watch') {
      this.dynamic.setPlayback(watchPlayback(this.doc, this.base, this.manifest));
      this.addOutlines();
    } else {
      this.selected = null;
      this.dynamic.setPanorama(this.bundle, this.manifest);
    }
    this.log({ type: 'layer', layer });
  }

  currentLayer(): Layer | null {
    return this.layer;
  }

  /** Go to event ``id``: the Watch layer, the clock paused at its first frame, the view
   * turned to its place. */
  activate(id: number): void {
    const e = this.doc?.events.find((ev) => ev.id === id);
    if (!e || !this.manifest) return;
    this.setLayer('watch');
    this.dynamic.pause();
    this.dynamic.setTime(e.first_frame);
    const [x, y] = eventPlace(e);
    const to = panoToSpherical(this.manifest, x, y);
    this.aimed = to;
    this.selected = id;
    for (const [k, b] of this.buttons) {
      if (k === id) b.setAttribute('aria-current', 'true');
      else b.removeAttribute('aria-current');
    }
    if (window.matchMedia?.('(prefers-reduced-motion: reduce)').matches) this.viewer.rotate(to);
    else void this.viewer.animate({ ...to, speed: 800 });
    this.log({ type: 'watch-event', id, kind: e.kind, frame: e.first_frame });
  }

  /** The events listed (the test hook). */
  events(): WatchEvent[] {
    return this.doc ? [...this.doc.events] : [];
  }

  /** The event last activated and where the view was turned for it (bundle degrees). */
  target(): { id: number; yawDeg: number; pitchDeg: number } | null {
    if (this.selected === null || !this.aimed) return null;
    return { id: this.selected, yawDeg: fromPsvYaw(this.aimed.yaw) * DEG, pitchDeg: this.aimed.pitch * DEG };
  }

  /** The watch's time now, in seconds of the video (null: the Watch layer is off). */
  timeS(): number | null {
    return this.layer === 'watch' && this.doc ? this.dynamic.time() / this.doc.fps : null;
  }

  /** The change outlines drawn now (the test hook). */
  changeMarkers(): ChangeMarkerState[] {
    const out: ChangeMarkerState[] = [];
    for (const e of this.changes()) {
      const m = this.markers.getMarkers().find((k) => k.id === `change:${e.id}`);
      if (!m) continue;
      const def = (m.definition as [number, number][][])[0] ?? [];
      const el = m.domElement as Element | null;
      const box = el && el.isConnected && el.getAttribute('d') ? el.getBoundingClientRect() : null;
      out.push({
        id: e.id,
        rect: e.panorama_rect,
        points: def.map(([yaw, pitch]) => [fromPsvYaw(yaw) * DEG, pitch * DEG]),
        now: this.nowIds.has(e.id),
        screen: box && box.width > 0 ? { left: box.left, top: box.top, right: box.right, bottom: box.bottom } : null,
      });
    }
    return out;
  }

  private changes(): WatchEvent[] {
    return (this.doc?.events ?? []).filter((e) => e.kind === 'change');
  }

  private addOutlines(): void {
    const m = this.manifest;
    if (!m) return;
    this.nowIds = new Set();
    for (const e of this.changes()) {
      this.markers.addMarker(
        {
          id: `change:${e.id}`,
          polygon: rectOutline(m, e.panorama_rect),
          svgStyle: CHANGE_STYLE,
          tooltip: { content: eventText(e), position: 'top center' },
          data: { kind: 'change', event: e.id, label: `Go to ${eventText(e)}` },
        },
        false,
      );
    }
    this.markers.renderMarkers();
    this.timeChanged(this.dynamic.time());
  }

  private removeOutlines(): void {
    for (const e of this.changes()) removeMarker(this.markers, `change:${e.id}`, false);
    this.nowIds = new Set();
  }

  /** The events there at frame ``t``: their buttons and outlines marked. */
  private timeChanged(t: number): void {
    if (this.layer !== 'watch' || !this.doc) return;
    const now = new Set(this.doc.events.filter((e) => t >= e.first_frame && t <= e.last_frame).map((e) => e.id));
    for (const [id, b] of this.buttons) b.classList.toggle('dmp-event-now', now.has(id));
    let changed = false;
    for (const e of this.changes()) {
      const was = this.nowIds.has(e.id);
      if (was === now.has(e.id)) continue;
      const key = `change:${e.id}`;
      if (!this.markers.getMarkers().some((k) => k.id === key)) continue;
      this.markers.updateMarker({ id: key, svgStyle: now.has(e.id) ? CHANGE_NOW_STYLE : CHANGE_STYLE }, false);
      changed = true;
    }
    this.nowIds = now;
    if (changed) this.markers.renderMarkers();
  }

  /** The panel: a title, the two layers, one button per event, the change map. */
  private render(): void {
    const doc = this.doc!;
    this.buttons.clear();
    this.layerButtons.clear();
    const title = document.createElement('h2');
    title.id = 'dmp-events-title';
    title.textContent = `Watch${doc.video ? ` of ${doc.video}` : ''}`;
    const layers = document.createElement('div');
    layers.className = 'dmp-layers';
    layers.setAttribute('role', 'group');
    layers.setAttribute('aria-label', 'Layer shown');
    for (const [l, text] of [
      ['watch', 'Watch'],
      ['bundle', 'Bundle'],
    ] as [Layer, string][]) {
      const b = document.createElement('button');
      b.type = 'button';
      b.className = 'dmp-layer';
      b.dataset.layer = l;
      b.textContent = text;
      b.title = l === 'watch' ? "The watched video's events" : "The bundle's own moving objects";
      b.setAttribute('aria-pressed', 'false');
      b.addEventListener('click', () => this.setLayer(l));
      layers.append(b);
      this.layerButtons.set(l, b);
    }
    const n = doc.events.length;
    const sum = document.createElement('p');
    sum.className = 'dmp-events-sum';
    sum.textContent =
      `${n} event${n === 1 ? '' : 's'} in ${doc.frames} frames (${secs(doc.frames / doc.fps)} s)` +
      (n ? '' : ': nothing moved or changed');
    const list = document.createElement('ol');
    list.className = 'dmp-events-list';
    list.setAttribute('aria-labelledby', title.id);
    for (const e of doc.events) {
      const li = document.createElement('li');
      const b = document.createElement('button');
      b.type = 'button';
      b.className = `dmp-event dmp-event-${e.kind}`;
      b.dataset.event = String(e.id);
      b.textContent = eventText(e);
      b.addEventListener('click', () => this.activate(e.id));
      li.append(b);
      list.append(li);
      this.buttons.set(e.id, b);
    }
    const parts: HTMLElement[] = [title, layers, sum, list];
    const map = doc.change_map ? bundleFile(this.base, doc.change_map) : null;
    if (map) {
      const a = document.createElement('a');
      a.href = map;
      a.target = '_blank';
      a.rel = 'noopener';
      a.textContent = 'Change map';
      parts.push(a);
    }
    this.panel.replaceChildren(...parts);
    this.panel.setAttribute('aria-labelledby', title.id); // a named region: "Watch of ..."
    this.panel.hidden = false;
  }
}
