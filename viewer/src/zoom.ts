// Zooming hot spots (§5 of the paper: multi-resolution): each zoom spot is outlined on the
// panorama; clicking it, or zooming in while it is in view, lays its levels over the
// panorama in place, level by level: level i appears once the screen asks for more detail
// than level i-1 (or the panorama, for level 0) holds. A level is its view (a levelled
// gnomonic image with feathered alpha, matched to the panorama's colours: see
// dmpano.multires.view) on the planar quad between its corners; a bundle written before
// views existed has its frame stretched over rect_in_panorama.

import type { Viewer } from '@photo-sphere-viewer/core';
import { events as psvEvents } from '@photo-sphere-viewer/core';
import type { MarkersPlugin } from '@photo-sphere-viewer/markers-plugin';

import { removeMarker } from './model';

import {
  type Manifest,
  type Spherical,
  type ZoomSpot,
  angleBetween,
  bundleFile,
  panoToSpherical,
  rectCorners,
  sphericalToPano,
  viewCorners,
} from './model';

export interface ShownLevel {
  spot: number;
  level: number;
  naturalWidth: number;
  naturalHeight: number;
  rectWidth: number;
}

export class ZoomSpots {
  private bundle = '';
  private manifest: Manifest | null = null;
  private spots: ZoomSpot[] = [];
  private opened: number | null = null;
  private shown = new Map<string, ShownLevel>();
  private loading = new Set<string>();
  private generation = 0;

  constructor(
    private readonly viewer: Viewer,
    private readonly markers: MarkersPlugin,
    /** told of a level image that does not load */
    private readonly onMissing: (url: string) => void = () => undefined,
  ) {
    const refresh = () => this.update();
    viewer.addEventListener(psvEvents.ZoomUpdatedEvent.type, refresh);
    viewer.addEventListener(psvEvents.PositionUpdatedEvent.type, refresh);
  }

  setPanorama(bundle: string, manifest: Manifest): void {
    this.generation += 1;
    for (const key of this.shown.keys()) removeMarker(this.markers, key, false);
    for (const s of this.spots) removeMarker(this.markers, `zoom:${s.id}`, false);
    this.shown.clear();
    this.loading.clear();
    this.opened = null;
    this.bundle = bundle;
    this.manifest = manifest;
    this.spots = (manifest.zoom_spots ?? []).filter((s) => Array.isArray(s.levels) && s.levels.length > 0);
    for (const s of this.spots) {
      const maxScale = Math.max(...s.levels.map((l) => l.scale));
      this.markers.addMarker(
        {
          id: `zoom:${s.id}`,
          polygon: rectCorners(manifest, s.panorama_rect),
          svgStyle: { fill: 'rgba(255, 200, 0, 0.12)', stroke: 'rgba(255, 200, 0, 0.9)', strokeWidth: '2px' },
          tooltip: { content: `Zoom ×${maxScale.toFixed(1)}`, position: 'top center' },
          data: { kind: 'zoom', spot: s.id },
        },
        false,
      );
    }
    this.markers.renderMarkers();
  }

  /** Centre and zoom the view on a spot; its levels then follow (see update). */
  open(id: number): void {
    const s = this.spots.find((z) => z.id === id);
    if (!s || !this.manifest) return;
    this.opened = id;
    const [x0, y0, x1, y1] = s.panorama_rect;
    const c = panoToSpherical(this.manifest, (x0 + x1) / 2, (y0 + y1) / 2);
    const top = panoToSpherical(this.manifest, (x0 + x1) / 2, y0);
    const bottom = panoToSpherical(this.manifest, (x0 + x1) / 2, y1);
    const fovDeg = (Math.abs(top.pitch - bottom.pitch) * 180) / Math.PI * 1.15;
    const zoom = this.viewer.dataHelper.fovToZoomLevel(fovDeg);
    void this.viewer.animate({ yaw: c.yaw, pitch: c.pitch, zoom, speed: 600 }).then(() => this.update());
    this.update();
  }

  /** How many times finer than the panorama the screen samples the view now. */
  neededScale(): number {
    if (!this.manifest) return 0;
    const vFov = (this.viewer.state.vFov * Math.PI) / 180;
    const pxPerRad = this.viewer.state.size.height / vFov;
    return pxPerRad / this.manifest.panorama.focal_px;
  }

  /** The finest sampling the data holds at the view's centre, in panorama pixels per
   * panorama pixel: the tiles' finest level, or the best zoom level of a spot there
   * (its image's pixels over the panorama pixels it covers). */
  finestScale(): number {
    const m = this.manifest;
    if (!m) return 1;
    const t = m.panorama.tiles;
    // the tiles' full width is 360°: their pixels per radian over the cylinder's (the focal)
    let best = t ? t.levels[t.levels.length - 1].width / (2 * Math.PI) / m.panorama.focal_px : 1;
    const [cx, cy] = sphericalToPano(m, this.viewer.getPosition());
    for (const s of this.spots) {
      if (!this.contains(s, cx, cy)) continue;
      for (const lv of s.levels) {
        const r = lv.rect_in_panorama;
        if (r[2] > r[0]) best = Math.max(best, lv.width / (r[2] - r[0]));
      }
    }
    return best;
  }

  private contains(s: ZoomSpot, cx: number, cy: number): boolean {
    const m = this.manifest!;
    const [x0, y0, x1, y1] = s.panorama_rect;
    const w = m.panorama.width;
    const xs = m.panorama.wraps ? [cx, cx - w, cx + w] : [cx];
    return xs.some((x) => x >= x0 && x <= x1) && cy >= y0 && cy <= y1;
  }

  /** Whether any of the spot is in view: its centre nearer the view's than half the
   * view's diagonal plus the spot's own angular radius. */
  private inView(s: ZoomSpot): boolean {
    const m = this.manifest!;
    const [x0, y0, x1, y1] = s.panorama_rect;
    const centre = panoToSpherical(m, (x0 + x1) / 2, (y0 + y1) / 2);
    const radius = Math.max(
      angleBetween(centre, panoToSpherical(m, x0, y0)),
      angleBetween(centre, panoToSpherical(m, x1, y1)),
    );
    const st = this.viewer.state;
    const half = (Math.hypot(st.hFov, st.vFov) / 2) * (Math.PI / 180);
    return angleBetween(this.viewer.getPosition(), centre) < half + radius;
  }

  update(): void {
    const m = this.manifest;
    if (!m) return;
    const [cx, cy] = sphericalToPano(m, this.viewer.getPosition());
    const need = this.neededScale();
    for (const s of this.spots) {
      const inside = this.contains(s, cx, cy);
      if (!inside && this.opened === s.id) this.opened = null;
      const active = (this.opened === s.id && inside) || (need > 1 && this.inView(s));
      let prevScale = 1;
      s.levels.forEach((lv, i) => {
        const key = `zoomlvl:${s.id}:${i}`;
        const want = active && (this.opened === s.id || need > prevScale);
        prevScale = lv.scale;
        if (want) this.show(s, i, key);
        else if (this.shown.has(key) || this.loading.has(key)) this.hide(key);
      });
    }
  }

  private show(s: ZoomSpot, i: number, key: string): void {
    if (this.shown.has(key) || this.loading.has(key) || !this.manifest) return;
    // level by level: level i waits until level i-1 is on screen
    if (i > 0 && !this.shown.has(`zoomlvl:${s.id}:${i - 1}`)) return;
    const lv = s.levels[i];
    const url = bundleFile(this.bundle, lv.view ? lv.view.image : lv.image);
    if (!url) return;
    const manifest = this.manifest;
    const gen = this.generation;
    this.loading.add(key);
    const img = new Image();
    img.onload = () => {
      if (gen !== this.generation || !this.loading.has(key)) return;
      this.loading.delete(key);
      this.markers.addMarker({
        id: key,
        imageLayer: url,
        position: lv.view ? viewCorners(lv.view) : rectCorners(manifest, lv.rect_in_panorama),
        zIndex: 10 + i,
        data: { kind: 'zoom-level', spot: s.id, level: i },
      });
      const r = lv.rect_in_panorama;
      this.shown.set(key, {
        spot: s.id,
        level: i,
        naturalWidth: img.naturalWidth,
        naturalHeight: img.naturalHeight,
        rectWidth: r[2] - r[0],
      });
      this.update(); // the next level may be wanted already
    };
    img.onerror = () => {
      if (this.loading.delete(key)) this.onMissing(url);
    };
    img.src = url;
  }

  private hide(key: string): void {
    this.loading.delete(key);
    if (this.shown.delete(key)) removeMarker(this.markers, key);
  }

  /** The levels on screen now (the test hook). */
  shownLevels(): ShownLevel[] {
    return [...this.shown.values()];
  }

  /** Each spot's id and centre (PSV's yaw and pitch). */
  centres(): { id: number; position: Spherical }[] {
    const m = this.manifest;
    if (!m) return [];
    return this.spots.map((s) => {
      const [x0, y0, x1, y1] = s.panorama_rect;
      return { id: s.id, position: panoToSpherical(m, (x0 + x1) / 2, (y0 + y1) / 2) };
    });
  }

  spotIds(): number[] {
    return this.spots.map((s) => s.id);
  }
}
