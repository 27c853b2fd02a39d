// Dynamic hot spots (§4 of the paper): the moving objects' sprites play over the
// background along their tracks. Each sprite is an imageLayer marker stretched over its
// recorded panorama_bbox for the frame shown; play / pause, a time slider (input frame
// numbers) and a speed choice drive the clock; clicking a sprite makes the view follow it.
// What plays is a Playback: a bundle's own objects on its input frames (bundlePlayback),
// or a watch's object events on the watched video's frames (watch.ts).

import type { Viewer } from '@photo-sphere-viewer/core';
import type { MarkersPlugin } from '@photo-sphere-viewer/markers-plugin';

import { removeMarker } from './model';

import { type Manifest, type Rect, type TrackFrame, bundleFile, panoToSpherical, rectCorners } from './model';

interface Track {
  id: number;
  frames: TrackFrame[];
}

/** What the clock plays: sprites over the panorama on a timeline of frame numbers. */
export interface Playback {
  /** the URL folder the sprites' paths are relative to */
  base: string;
  /** the panorama the sprites lie on (their places are its pixels) */
  manifest: Manifest;
  tracks: Track[];
  /** frames per second of the timeline */
  fps: number;
  /** frame numbers between two frames of the source: a sprite holds for at most
   * MAX_SKIP + 1 of them, then its object is not seen until its next frame */
  step: number;
  /** the input frames the build registered, ascending (the frame stride interpolates
   * the others): a sprite holds for at most MAX_SKIP + 1 of them (default: every frame
   * ``step`` apart) */
  registered?: number[];
  /** the clock's first and last frame (default: the tracks' first and last; without
   * tracks, the bar is hidden) */
  range?: [number, number];
  /** the time slider's accessible name */
  name: string;
  /** what the bar says at frame ``t`` (default ``frame N``) */
  label?: (t: number) => string;
  /** what the slider says at frame ``t`` to a screen reader (default ``input frame N``) */
  valueText?: (t: number) => string;
}

/** A bundle's own moving objects, on its input frame numbers. */
export function bundlePlayback(bundle: string, manifest: Manifest): Playback {
  // input frames between two selected frames (--step)
  const sel = (manifest.frames ?? []).map((f) => f.index);
  const gaps = sel.slice(1).map((v, i) => v - sel[i]).filter((d) => d > 0);
  // the objects are found on the registered frames only (a slow pan's stride)
  const registered = (manifest.frames ?? [])
    .filter((f) => f.status !== 'interpolated')
    .map((f) => f.index)
    .sort((a, b) => a - b);
  return {
    base: bundle,
    manifest,
    tracks: manifest.objects?.tracks ?? [],
    fps: manifest.source?.fps > 0 ? manifest.source.fps : 30,
    step: gaps.length ? Math.min(...gaps) : 1,
    registered,
    name: 'Time of the moving objects',
  };
}

/** Frames a track may miss and continue (dmpano.dynamic.track's _MAX_SKIP). */
const MAX_SKIP = 3;

export interface SpriteState {
  id: number;
  index: number;
  panorama_bbox: Rect;
  panorama_xy: [number, number];
  sprite: string;
}

/** Sprites decoded ahead of the playhead. The markers load their image through PSV's
 * texture loader, which caches nothing without a key: an image from here is there at
 * once, so a sprite is never re-created invisible while its image loads. */
export class SpriteImages {
  private readonly images = new Map<string, HTMLImageElement>();
  private readonly loading = new Set<string>();
  private readonly queue: string[] = [];
  private active = 0;

  constructor(
    /** told when an image is decoded */
    private readonly onReady: (url: string) => void,
    /** told of an image that does not load */
    private readonly onMissing: (url: string) => void,
    private readonly parallel = 6,
    private readonly limit = 4000,
  ) {}

  get(url: string): HTMLImageElement | undefined {
    return this.images.get(url);
  }

  has(url: string): boolean {
    return this.images.has(url);
  }

  /** Load ``urls`` in this order, after what is queued; ``first`` ones before all. */
  want(urls: string[], first = false): void {
    const fresh = urls.filter((u) => !this.images.has(u) && !this.loading.has(u));
    for (const u of fresh) this.loading.add(u);
    if (first) this.queue.unshift(...fresh);
    else this.queue.push(...fresh);
    this.pump();
  }

  clear(): void {
    this.images.clear();
    this.queue.length = 0;
    this.loading.clear();
  }

  count(): number {
    return this.images.size;
  }

  private pump(): void {
    while (this.active < this.parallel && this.queue.length) {
      const url = this.queue.shift()!;
      if (!this.loading.has(url)) continue; // cleared meanwhile
      this.active++;
      const img = new Image();
      img.src = url;
      img
        .decode()
        .then(() => {
          if (!this.loading.delete(url)) return;
          if (this.images.size >= this.limit) this.images.delete(this.images.keys().next().value!);
          this.images.set(url, img);
          this.onReady(url);
        })
        .catch(() => {
          if (this.loading.delete(url)) this.onMissing(url);
        })
        .finally(() => {
          this.active--;
          this.pump();
        });
    }
  }
}

/** Sprite frames decoded ahead of the one shown, per track. */
const AHEAD = 12;

export class Dynamic {
  private bundle = '';
  private manifest: Manifest | null = null;
  private tracks: Track[] = [];
  private t = 0;
  private tMin = 0;
  private tMax = 0;
  private fps = 30;
  private name = '';
  private labelOf: (t: number) => string = (t) => `frame ${Math.floor(t)}`;
  private valueTextOf: (t: number) => string = (t) => `input frame ${Math.floor(t)}`;
  private readonly listeners: ((t: number) => void)[] = [];
  private step = 1; // input frame numbers between selected frames
  private registered: number[] | null = null; // ascending, when the stride skipped some
  private speed = 1;
  private playing = false;
  private last = 0;
  private shown = new Map<number, TrackFrame>();
  private followed: number | null = null;
  private readonly slider: HTMLInputElement;
  private readonly playBtn: HTMLButtonElement;
  private readonly label: HTMLSpanElement;
  private readonly speedSel: HTMLSelectElement;

  constructor(
    private readonly viewer: Viewer,
    private readonly markers: MarkersPlugin,
    private readonly bar: HTMLElement,
    private readonly log: (e: Record<string, unknown>) => void,
    private readonly images: SpriteImages,
  ) {
    this.playBtn = document.createElement('button');
    this.playBtn.className = 'dmp-play';
    this.playBtn.addEventListener('click', () => (this.playing ? this.pause() : this.play()));
    this.slider = document.createElement('input');
    this.slider.type = 'range';
    this.slider.className = 'dmp-time';
    this.slider.addEventListener('input', () => this.setTime(Number(this.slider.value)));
    this.speedSel = document.createElement('select');
    this.speedSel.className = 'dmp-speed';
    this.speedSel.setAttribute('aria-label', 'Playback speed');
    for (const s of [0.25, 0.5, 1, 2, 4]) {
      const o = document.createElement('option');
      o.value = String(s);
      o.textContent = `${s}×`;
      if (s === 1) o.selected = true;
      this.speedSel.append(o);
    }
    this.speedSel.addEventListener('change', () => (this.speed = Number(this.speedSel.value)));
    this.label = document.createElement('span');
    this.label.className = 'dmp-frame';
    bar.replaceChildren(this.playBtn, this.slider, this.speedSel, this.label);
    requestAnimationFrame((now) => this.tick(now));
  }

  /** Play the bundle's own objects (see bundlePlayback). */
  setPanorama(bundle: string, manifest: Manifest): void {
    this.setPlayback(bundlePlayback(bundle, manifest));
  }

  /** Play ``p`` from its first frame, paused; what was shown goes. */
  setPlayback(p: Playback): void {
    const bundle = p.base;
    for (const id of this.shown.keys()) removeMarker(this.markers, `sprite:${id}`, false);
    this.shown.clear();
    this.followed = null;
    this.bundle = bundle;
    this.manifest = p.manifest;
    this.fps = p.fps > 0 ? p.fps : 30;
    this.step = p.step > 0 ? p.step : 1;
    this.registered = p.registered && p.registered.length ? p.registered : null;
    this.name = p.name;
    this.labelOf = p.label ?? ((t) => `frame ${Math.floor(t)}`);
    this.valueTextOf = p.valueText ?? ((t) => `input frame ${Math.floor(t)}`);
    this.slider.setAttribute('aria-label', p.name);
    this.tracks = p.tracks
      .filter((tr) => Array.isArray(tr.frames) && tr.frames.length > 0)
      .map((tr) => ({ id: tr.id, frames: [...tr.frames].sort((a, b) => a.index - b.index) }));
    const idx = this.tracks.flatMap((tr) => tr.frames.map((f) => f.index));
    if (p.range) {
      [this.tMin, this.tMax] = p.range;
      this.bar.hidden = this.tMax <= this.tMin;
    } else {
      this.bar.hidden = idx.length === 0;
      this.tMin = idx.length ? Math.min(...idx) : 0;
      this.tMax = idx.length ? Math.max(...idx) : 0;
    }
    this.slider.min = String(this.tMin);
    this.slider.max = String(this.tMax);
    this.slider.step = '1';
    this.pause();
    // every sprite, by time (the first frames first): playback then never waits
    this.images.clear();
    const urls = this.tracks
      .flatMap((tr) => tr.frames.map((f) => [f.index, bundleFile(bundle, f.sprite)] as const))
      .filter((e): e is readonly [number, string] => e[1] !== null)
      .sort((a, b) => a[0] - b[0])
      .map((e) => e[1]);
    this.images.want(urls);
    this.setTime(this.tMin);
    this.markers.renderMarkers();
  }

  /** A sprite image has been decoded: show it if it is the one due (a paused clock does
   * not tick). */
  /** How many frames the sprite of frame ``from`` has been held at the clock's time: the
   * registered frames after it up to now (or the frames ``step`` apart without a list). */
  private held(from: number): number {
    const reg = this.registered;
    if (!reg) return (this.t - from) / this.step;
    const upto = (x: number): number => {
      let lo = 0;
      let hi = reg.length;
      while (lo < hi) {
        const mid = (lo + hi) >> 1;
        if (reg[mid] <= x) lo = mid + 1;
        else hi = mid;
      }
      return lo;
    };
    return upto(this.t) - upto(from);
  }

  imageReady(): void {
    if (!this.playing) this.setTime(this.t);
  }

  /** Whether every sprite of the panorama is decoded (the test hook). */
  allLoaded(): boolean {
    return this.tracks.every((tr) =>
      tr.frames.every((f) => {
        const url = bundleFile(this.bundle, f.sprite);
        return url === null || this.images.has(url);
      }),
    );
  }

  /** Call ``f`` with the frame shown each time the clock is set (played or sought). */
  onTime(f: (t: number) => void): void {
    this.listeners.push(f);
  }

  /** The frames per second of the timeline playing. */
  framesPerSecond(): number {
    return this.fps;
  }

  /** The time slider's name (what plays: the bundle's objects, or the watch's). */
  playbackName(): string {
    return this.name;
  }

  play(): void {
    if (this.bar.hidden) return; // nothing to play
    this.playing = true;
    this.playBtn.textContent = '❚❚';
    this.playBtn.title = 'Pause';
    this.playBtn.setAttribute('aria-label', 'Pause the moving objects');
  }

  pause(): void {
    this.playing = false;
    this.playBtn.textContent = '▶';
    this.playBtn.title = 'Play';
    this.playBtn.setAttribute('aria-label', 'Play the moving objects');
  }

  isPlaying(): boolean {
    return this.playing;
  }

  time(): number {
    return this.t;
  }

  range(): [number, number] {
    return [this.tMin, this.tMax];
  }

  getSpeed(): number {
    return this.speed;
  }

  setSpeed(s: number): void {
    this.speed = s;
    this.speedSel.value = String(s);
  }

  follow(id: number): void {
    this.followed = id;
    this.log({ type: 'follow', id });
    this.aim();
  }

  followedId(): number | null {
    return this.followed;
  }

  private tick(now: number): void {
    const dt = this.last ? Math.min(0.25, (now - this.last) / 1000) : 0;
    this.last = now;
    if (this.playing && this.tMax > this.tMin) {
      let t = this.t + dt * this.fps * this.speed;
      if (t > this.tMax) t = this.tMin + (t - this.tMax) % Math.max(1, this.tMax - this.tMin);
      this.setTime(t);
    }
    requestAnimationFrame((n) => this.tick(n));
  }

  /** Show every track at input frame ``t`` (its latest frame at or before t). */
  setTime(t: number): void {
    const m = this.manifest;
    if (!m) return;
    this.t = Math.min(this.tMax, Math.max(this.tMin, t));
    this.slider.value = String(Math.floor(this.t));
    this.label.textContent = this.labelOf(this.t);
    this.slider.setAttribute('aria-valuetext', this.valueTextOf(this.t));
    let changed = false;
    for (const tr of this.tracks) {
      const first = tr.frames[0].index;
      const lastIdx = tr.frames[tr.frames.length - 1].index;
      let f: TrackFrame | null = null;
      if (this.t >= first && this.t <= lastIdx) {
        for (const fr of tr.frames) {
          if (fr.index <= this.t) f = fr;
          else break;
        }
        // a gap longer than the tracker bridges (one object met again later, joined into
        // its track): hidden rather than frozen at its old place meanwhile
        if (f && this.held(f.index) > MAX_SKIP + 1) f = null;
      }
      const key = `sprite:${tr.id}`;
      const cur = this.shown.get(tr.id);
      const url = f ? bundleFile(this.bundle, f.sprite) : null;
      if (!f || !url) {
        if (cur) {
          removeMarker(this.markers, key, false);
          this.shown.delete(tr.id);
          changed = true;
        }
        continue;
      }
      if (cur === f) continue;
      if (!this.images.has(url)) {
        // not decoded yet: ask for it (and the next ones) first, and keep what is shown
        const k = tr.frames.indexOf(f);
        const next = tr.frames.slice(k, k + AHEAD).map((g) => bundleFile(this.bundle, g.sprite));
        this.images.want(next.filter((u): u is string => u !== null), true);
        continue;
      }
      const cfg = {
        id: key,
        imageLayer: url,
        position: rectCorners(m, f.panorama_bbox),
        zIndex: 5,
        tooltip: { content: `object ${Number(tr.id)}`, position: 'top center' },
        data: { kind: 'sprite', track: tr.id },
      };
      // re-created rather than updated: an updated 3D marker keeps the bounding sphere of
      // its first position, and three.js then culls it once that place leaves the view
      if (cur) removeMarker(this.markers, key, false);
      this.markers.addMarker(cfg, false);
      this.shown.set(tr.id, f);
      changed = true;
    }
    if (changed) {
      this.markers.renderMarkers();
      // a 3D marker removed without a render stays drawn until the scene is drawn again
      this.viewer.needsUpdate();
      this.aim();
    }
    for (const f of this.listeners) f(this.t);
  }

  private aim(): void {
    if (this.followed === null || !this.manifest) return;
    const f = this.shown.get(this.followed);
    if (!f) return;
    const [x, y] = f.panorama_xy;
    this.viewer.rotate(panoToSpherical(this.manifest, x, y));
  }

  /** The sprites on screen now (the test hook). */
  positions(): SpriteState[] {
    return [...this.shown.entries()].map(([id, f]) => ({
      id,
      index: f.index,
      panorama_bbox: f.panorama_bbox,
      panorama_xy: f.panorama_xy,
      sprite: f.sprite,
    }));
  }
}
