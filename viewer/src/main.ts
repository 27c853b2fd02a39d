// dmpano viewer: a bundle or a tour of bundles on Photo Sphere Viewer (§6 of the paper).
// Reads /site.json (written by dmpano.view.site), each panorama's manifest.json, and shows
// the tiled panorama with its zoom spots (multi-resolution), moving objects (dynamic) and
// authored hot spots, linked as a virtual tour with a map and a gallery; with a watch's
// events (dmpano view --events), its Watch layer and events list (watch.ts).

import { DEFAULTS, Viewer, events as psvEvents } from '@photo-sphere-viewer/core';
import { EquirectangularTilesAdapter } from '@photo-sphere-viewer/equirectangular-tiles-adapter';
import { padTiles } from './tiles';
import { GalleryPlugin } from '@photo-sphere-viewer/gallery-plugin';
import { MapPlugin } from '@photo-sphere-viewer/map-plugin';
import { MarkersPlugin, type MarkerConfig } from '@photo-sphere-viewer/markers-plugin';
import {
  VirtualTourPlugin,
  type VirtualTourNode,
} from '@photo-sphere-viewer/virtual-tour-plugin';
import { VisibleRangePlugin } from '@photo-sphere-viewer/visible-range-plugin';

import '@photo-sphere-viewer/core/index.css';
import '@photo-sphere-viewer/markers-plugin/index.css';
import '@photo-sphere-viewer/virtual-tour-plugin/index.css';
import '@photo-sphere-viewer/map-plugin/index.css';
import '@photo-sphere-viewer/gallery-plugin/index.css';
import './style.css';

import { Dynamic, SpriteImages } from './dynamic';
import {
  type Hotspot,
  type Manifest,
  type SiteDoc,
  type SitePanorama,
  bundleFile,
  escapeHtml,
  fromPsvYaw,
  isHttpUrl,
  panoToSpherical,
  psvYaw,
} from './model';
import { LoadError, Problems, REBUILD, REEXPORT, REWATCH, fetchJson, isAbort, loadDetail, whyNotLoaded } from './errors';
import { EdgeArrows } from './edges';
import { type Layer, type WatchDoc, WatchLayer } from './watch';
import { ZoomSpots } from './zoom';

interface Loaded {
  site: SitePanorama;
  manifest: Manifest;
}

const DEG = Math.PI / 180;
/** a tour arrow: a chevron in a ring (drawn in currentColor) */
const ARROW_SVG =
  '<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 100 100" aria-hidden="true">' +
  '<circle cx="50" cy="50" r="42" fill="none" stroke="currentColor" stroke-width="7"/>' +
  '<path d="M28 60 L50 38 L72 60" fill="none" stroke="currentColor" stroke-width="9" ' +
  'stroke-linecap="round" stroke-linejoin="round"/></svg>';
const t0 = performance.now();
const eventLog: Record<string, unknown>[] = [];
const errors: string[] = [];

function log(e: Record<string, unknown>): void {
  eventLog.push({ t: performance.now(), ...e });
}

const problems = new Problems(document.getElementById('error')!);
// reachable before the site has loaded (the test hook's `problems` once it has)
(window as unknown as { dmpanoProblems: Problems }).dmpanoProblems = problems;

/** PSV's multi-level tile panorama of a bundle (see dmpano.multires.tiles). */
function tilePanorama(p: Loaded): unknown {
  const t = p.manifest.panorama.tiles;
  if (!t) throw new Error(`panorama ${p.site.id} has no tiles`);
  // untrusted bundles: the tile folder and pattern must stay inside the bundle
  const pattern = /^[A-Za-z0-9_{}.\/-]+$/.test(t.tile_pattern) && !t.tile_pattern.includes('..');
  const baseUrl = bundleFile(p.site.bundle, t.base_url);
  if (!pattern || !baseUrl || !bundleFile(p.site.bundle, t.base.image)) {
    throw new Error(`panorama ${p.site.id}: unusable tile layout`);
  }
  const base = baseUrl + '/';
  return {
    baseUrl: base + t.base.image,
    basePanoData: {
      fullWidth: t.base.full_width,
      fullHeight: t.base.full_height,
      croppedWidth: t.base.cropped_width,
      croppedHeight: t.base.cropped_height,
      croppedX: t.base.cropped_x,
      croppedY: t.base.cropped_y,
    },
    // `padding` rides along in PSV's tile config, for padTiles (tiles.ts)
    levels: t.levels.map((l) => ({ width: l.width, cols: l.cols, rows: l.rows, padding: l.padding ?? 0 })),
    tileUrl: (col: number, row: number, level: number) => {
      const l = t.levels[level];
      if (!l) return null;
      const inside =
        col >= l.col_range[0] && col < l.col_range[1] && row >= l.row_range[0] && row < l.row_range[1];
      if (!inside) return null;
      return (
        base +
        t.tile_pattern
          .replace('{level}', String(level))
          .replace('{row}', String(row))
          .replace('{col}', String(col))
      );
    },
  };
}

/** Widest vertical field of view (degrees) that stays inside the panorama's latitudes. */
function fovLimit(p: Loaded): number {
  const [lo, hi] = p.manifest.panorama.tiles!.pitch_range_deg;
  return Math.max(5, Math.min(80, (hi - lo) * 0.97));
}

/** The map's spots for the keyboard: PSV draws them on a canvas, out of the tab order.
 * One named button per panorama on the map, in the map's corner, visible while focused:
 * focusing it lights its spot, Enter or Space (or a click) travels there. */
function mapKeys(map: MapPlugin, tour: VirtualTourPlugin, site: SiteDoc): void {
  const host = document.querySelector('.psv-map');
  if (!host) return;
  const nav = document.createElement('nav');
  nav.className = 'dmp-map-keys';
  nav.setAttribute('aria-label', 'Panoramas on the map');
  for (const sp of site.panoramas) {
    if (!sp.map_xy) continue;
    const b = document.createElement('button');
    b.type = 'button';
    b.textContent = `Map: go to ${sp.title ?? sp.id}`;
    b.setAttribute('aria-label', b.textContent);
    b.dataset.node = sp.id;
    b.addEventListener('focus', () => map.setActiveHotspot(sp.id));
    b.addEventListener('blur', () => map.setActiveHotspot(null));
    b.addEventListener('click', () => void tour.setCurrentNode(sp.id));
    b.addEventListener('keydown', (e) => e.stopPropagation()); // not the viewer's keys
    nav.appendChild(b);
  }
  host.appendChild(nav);
}

/** A 1 x 1 transparent image (what an aborted marker image is given instead). */
function emptyImage(): HTMLImageElement {
  const img = new Image(1, 1);
  img.src = 'data:image/gif;base64,R0lGODlhAQABAIAAAAAAAP///yH5BAEAAAAALAAAAAABAAEAAAIBRAA7';
  return img;
}

/** What a hot spot does, for its accessible name. */
const HOTSPOT_WORD: Record<string, string> = { link: 'Open link', media: 'Play media', travel: 'Go to' };

/** Make ``el`` a keyboard control: focusable, a button named ``label``, Enter and Space
 * run ``act`` (a mouse click stays PSV's). */
function focusable(el: Element, label: string, act: () => void): void {
  const h = el as HTMLElement;
  h.dataset.dmpFocus = '1';
  el.setAttribute('tabindex', '0');
  el.setAttribute('role', 'button');
  el.setAttribute('aria-label', label);
  el.addEventListener('keydown', (e) => {
    const k = (e as KeyboardEvent).key;
    if (k !== 'Enter' && k !== ' ') return;
    e.preventDefault();
    e.stopPropagation(); // not the viewer's own keys (Space plays the objects)
    act();
  });
}

function hotspotMarker(p: Loaded, h: Hotspot): MarkerConfig | null {
  const [x, y] = h.panorama_xy;
  const pos = panoToSpherical(p.manifest, x, y);
  const title = escapeHtml(h.title ?? h.id);
  const desc = h.description ? `<br><small>${escapeHtml(h.description)}</small>` : '';
  return {
    id: `hotspot:${h.id}`,
    position: pos,
    html: `<div class="dmp-hotspot dmp-hotspot-${h.kind}"></div>`,
    size: { width: 26, height: 26 },
    anchor: 'center center',
    tooltip: { content: title + desc, position: 'top center' },
    data: { kind: 'hotspot', hotspot: h },
  };
}

function main(site: SiteDoc, loaded: Map<string, Loaded>, watches: Map<string, WatchDoc>): void {
  const container = document.getElementById('viewer')!;
  const titleEl = document.getElementById('title')!;
  titleEl.textContent = site.title ?? '';
  document.title = site.title ? `${site.title} — dmpano` : 'dmpano';
  const ids = site.panoramas.map((p) => p.id);
  const hasMap = !!site.map && site.panoramas.some((p) => p.map_xy);
  const nodes: VirtualTourNode[] = site.panoramas.map((sp) => {
    const p = loaded.get(sp.id)!;
    const links = site.links
      .filter((l) => l.from === sp.id && ids.includes(l.to))
      .map((l) => ({
        nodeId: l.to,
        position: { yaw: psvYaw(l.yaw_deg * DEG), pitch: 0 },
        data: { targetYawDeg: l.target_yaw_deg ?? null },
      }));
    const markers = (sp.hotspots ?? [])
      .map((h) => hotspotMarker(p, h))
      .filter((m): m is MarkerConfig => m !== null);
    const t = p.manifest.panorama.tiles!;
    return {
      id: sp.id,
      panorama: tilePanorama(p),
      name: escapeHtml(sp.title ?? sp.id),
      caption: escapeHtml(sp.title ?? sp.id),
      thumbnail: bundleFile(sp.bundle, `${t.base_url}/${t.base.image}`) ?? undefined,
      links,
      markers,
      map: hasMap && sp.map_xy ? { x: sp.map_xy[0], y: sp.map_xy[1] } : false,
    } as VirtualTourNode;
  });
  // a deep link ?pano=&yaw=&pitch=&zoom=&t= (or the same after #) opens that view
  const link = readViewLink();
  const start = (link.pano ? loaded.get(link.pano) : undefined) ?? loaded.get(site.start) ?? loaded.get(ids[0])!;
  // a link without pano= is a view of the start (a single bundle's site)
  const linkApplies = link.pano === null || link.pano === start.site.id;
  // whether the move to the panorama being entered set its view (travel target_yaw_deg,
  // or the deep link's yaw for the first one)
  let arrivalYawSet = linkApplies && link.yaw !== null;
  // the deep link's object time, set once the first panorama's objects are in place
  let pendingT = linkApplies ? link.t : null;
  // and its zoom level, applied again once the data's zoom limit is known (capZoom)
  let pendingZoom = linkApplies ? link.zoom : null;
  // and its layer (a watch's events, or the bundle's own objects: the watch by default)
  let pendingLayer: Layer = (linkApplies ? link.layer : null) ?? 'watch';
  /** the fix for a file that does not load: a watch's, or a bundle's */
  const fixFor = (url: string) =>
    site.panoramas.some((sp) => sp.events && url.startsWith(sp.events)) ? REWATCH : REBUILD;

  const plugins: unknown[] = [
    [VisibleRangePlugin, {}],
    [MarkersPlugin, { clickEventOnMarker: false }],
  ];
  if (hasMap) {
    plugins.push([
      MapPlugin,
      {
        size: '220px',
        position: 'bottom left',
        static: true,
        spotStyle: { size: 14, color: '#ffffff', borderColor: '#1e78e6', borderSize: 3 },
      },
    ]);
  }
  if (site.panoramas.length > 1) plugins.push([GalleryPlugin, { visibleOnLoad: false }]);
  plugins.push([
    VirtualTourPlugin,
    {
      nodes,
      startNodeId: start.site.id,
      renderMode: '3d',
      preload: false,
      // the arrows are buttons: named after their target, Enter or Space travels
      arrowStyle: {
        element: (l: { nodeId: string }) => {
          const b = document.createElement('button');
          b.type = 'button';
          b.className = 'psv-virtual-tour-arrow dmp-arrow';
          b.innerHTML = ARROW_SVG;
          const target = site.panoramas.find((sp) => sp.id === l.nodeId);
          b.setAttribute('aria-label', `Go to ${target?.title ?? l.nodeId}`);
          b.addEventListener('keydown', (e) => {
            if (e.key !== 'Enter' && e.key !== ' ') return;
            e.preventDefault();
            e.stopPropagation();
            void tour.setCurrentNode(l.nodeId);
          });
          return b;
        },
        size: { width: 80, height: 80 },
      },
      // a tour link's target_yaw_deg sets the view on arrival
      transitionOptions: (_to: VirtualTourNode, _from?: VirtualTourNode, link?: { data?: { targetYawDeg?: number | null } }) => {
        const yaw = link?.data?.targetYawDeg;
        if (typeof yaw === 'number') arrivalYawSet = true;
        return {
          showLoader: true,
          speed: 800,
          effect: 'fade',
          rotation: true,
          ...(typeof yaw === 'number' ? { rotateTo: { yaw: psvYaw(yaw * DEG), pitch: 0 } } : {}),
        };
      },
      map: hasMap
        ? { imageUrl: site.map!.image, size: { width: site.map!.width, height: site.map!.height } }
        : undefined,
    },
  ]);
  const infoButton = {
    id: 'dmp-info',
    title: 'About this panorama (build summary and report)',
    content: '<span aria-hidden="true" style="font:bold 18px serif">i</span>',
    onClick: () => info.toggle(),
  };
  const navbar = [
    'zoom',
    'move',
    ...(site.panoramas.length > 1 ? ['gallery'] : []),
    'caption',
    infoButton,
    'fullscreen',
  ];
  const viewer = new Viewer({
    container,
    adapter: [EquirectangularTilesAdapter, { showErrorTile: false, baseBlur: false }],
    plugins: plugins as never,
    navbar,
    keyboard: 'always',
    // Space plays and pauses the moving objects (the arrows, +/- and PageUp/Down as PSV's)
    keyboardActions: {
      ...DEFAULTS.keyboardActions,
      ' ': () => (dynamic.isPlaying() ? dynamic.pause() : dynamic.play()),
    },
    mousewheelCtrlKey: false,
    touchmoveTwoFingers: false,
    defaultZoomLvl: linkApplies && link.zoom !== null ? link.zoom : 0,
    defaultYaw: psvYaw((linkApplies && link.yaw !== null ? link.yaw : 0) * DEG),
    defaultPitch: (linkApplies && link.pitch !== null ? link.pitch : 0) * DEG,
    minFov: 4, // then the data's own limit (capZoom)
    maxFov: fovLimit(start),
    loadingTxt: 'Loading…',
  });
  padTiles((viewer as unknown as { adapter: unknown }).adapter); // an internal of PSV's
  // fullscreen takes the whole application (title, timeline, media panel), not the
  // panorama alone; where an element cannot go fullscreen (an iPhone) PSV's fallback stays
  const app = document.body;
  if (typeof app.requestFullscreen === 'function') {
    viewer.isFullscreenEnabled = () => document.fullscreenElement === app;
    viewer.enterFullscreen = () => {
      if (!document.fullscreenElement) app.requestFullscreen().catch((err) => errors.push(String(err)));
    };
    viewer.exitFullscreen = () => {
      if (document.fullscreenElement) document.exitFullscreen().catch(() => undefined);
    };
  }
  // every image PSV loads (the base, the tiles, the sprites) goes through its texture
  // loader: a failure is named in the error overlay (the base's stops the page)
  const bases = new Set(nodes.map((n) => (n.panorama as { baseUrl: string }).baseUrl));
  const loader = viewer.textureLoader;
  const loadImage = loader.loadImage.bind(loader);
  const sprites = new SpriteImages(
    () => dynamic.imageReady(),
    (url) => problems.addFailed(url, null, fixFor(url)),
  );
  loader.loadImage = (url: string, ...rest: unknown[]) => {
    const decoded = sprites.get(url); // a sprite decoded ahead: at once
    if (decoded) return Promise.resolve(decoded);
    return (loadImage as (u: string, ...r: unknown[]) => Promise<HTMLImageElement>)(url, ...rest).catch((err: unknown) => {
      // a base image is the panorama-error below (its first load starts before this)
      if (!isAbort(err) && !bases.has(url)) problems.addFailed(url, err, fixFor(url));
      // a marker's image (a sprite, a zoom level) whose load PSV aborts on travel: the
      // markers plugin has no catch for it, so it would surface as an uncaught error; the
      // marker is going anyway, give it an empty image (tiles keep PSV's abort)
      if (isAbort(err) && !bases.has(url) && !url.includes('/tiles/')) return emptyImage();
      throw err;
    });
  };
  viewer.addEventListener(psvEvents.PanoramaErrorEvent.type, (e) => {
    const url = (e.panorama as { baseUrl?: unknown } | null)?.baseUrl;
    if (typeof url !== 'string') {
      problems.stop(`Could not show the panorama (${loadDetail(e.error)}).`, null, REBUILD);
      return;
    }
    void whyNotLoaded(url, e.error).then((why) => problems.stop(`Could not load the panorama's image (${why}):`, url, REBUILD));
  });
  const markers = viewer.getPlugin(MarkersPlugin) as MarkersPlugin;
  const tour = viewer.getPlugin(VirtualTourPlugin) as VirtualTourPlugin;
  const range = viewer.getPlugin(VisibleRangePlugin) as VisibleRangePlugin;
  const map = hasMap ? (viewer.getPlugin(MapPlugin) as MapPlugin) : null;
  if (map) mapKeys(map, tour, site);
  const zoom = new ZoomSpots(viewer, markers, (url) => problems.addFailed(url, null));
  const dynamic = new Dynamic(viewer, markers, document.getElementById('dynamic')!, log, sprites);
  const eventsPanel = document.getElementById('events')!;
  eventsPanel.addEventListener('keydown', (e) => e.stopPropagation()); // not the viewer's keys
  const watch = new WatchLayer(viewer, markers, dynamic, eventsPanel, log);
  const media = new MediaPanel(document.getElementById('media')!, log);
  const info = new InfoPanel(document.getElementById('info')!);
  // arrows toward the objects shown now and the zoom spots, when out of view
  const edges = new EdgeArrows(viewer, document.getElementById('edges')!, () => [
    ...dynamic.positions().map((o) => {
      const position = panoToSpherical(current.manifest, o.panorama_xy[0], o.panorama_xy[1]);
      return {
        key: `object:${o.id}`,
        label: `object ${o.id}`,
        position,
        go: () => void viewer.animate({ ...position, speed: 800 }),
      };
    }),
    ...zoom.centres().map((c) => ({
      key: `zoom:${c.id}`,
      label: `zoom spot ${c.id}`,
      position: c.position,
      go: () => zoom.open(c.id),
    })),
  ]);
  let current: Loaded = start;
  let firstViewMs: number | null = null; // from the script's start
  let firstViewAt: number | null = null; // from the navigation's start
  /** Whether the view's yaw is inside a partial panorama's span (bundle degrees). */
  function inYawRange(r: [number, number]): boolean {
    const y = fromPsvYaw(viewer.getPosition().yaw) / DEG;
    return y >= r[0] && y <= r[1];
  }

  /** Field limits and the per-panorama layers of the panorama now shown. */
  function enter(p: Loaded): void {
    current = p;
    const t = p.manifest.panorama.tiles!;
    const [lo, hi] = t.pitch_range_deg;
    // the view never shows above or below the cylinder (no black poles)
    const maxFov = fovLimit(p);
    if (Math.abs((viewer.config.maxFov ?? 0) - maxFov) > 1e-6) {
      viewer.setOption('maxFov', maxFov);
      rezoom(viewer.getZoomLevel()); // the new limit takes effect at once
    }
    // a small margin: the cylinder's outermost rows are often only partly filled
    const margin = (hi - lo) * 0.01;
    range.setVerticalRange([(lo + margin) * DEG, (hi - margin) * DEG]);
    if (t.yaw_range_deg) {
      range.setHorizontalRange([psvYaw(t.yaw_range_deg[0] * DEG), psvYaw(t.yaw_range_deg[1] * DEG)]);
    } else {
      range.setHorizontalRange(null);
    }
    zoom.setPanorama(p.site.bundle, p.manifest);
    capZoom();
    if (pendingZoom !== null) viewer.zoom(pendingZoom);
    pendingZoom = null;
    info.setPanorama(p);
    // the bundle's own objects, or the watch's events on its timeline
    watch.setPanorama(p.site.bundle, p.manifest, watches.get(p.site.id) ?? null, p.site.events ?? '', pendingLayer);
    pendingLayer = 'watch';
    if (pendingT !== null) dynamic.setTime(pendingT);
    pendingT = null;
    if (t.yaw_range_deg && (!arrivalYawSet || !inYawRange(t.yaw_range_deg))) {
      const mid = (t.yaw_range_deg[0] + t.yaw_range_deg[1]) / 2;
      viewer.rotate({ yaw: psvYaw(mid * DEG), pitch: 0 });
    }
    arrivalYawSet = false;
    map?.setActiveHotspot(null);
    log({ type: 'panorama', id: p.site.id });
  }

  // the URL follows the view (replaceState, debounced): a view can be copied and shared
  let urlTimer: number | undefined;
  function followInUrl(): void {
    window.clearTimeout(urlTimer);
    urlTimer = window.setTimeout(() => {
      const q = new URLSearchParams();
      q.set('pano', current.site.id);
      q.set('yaw', (fromPsvYaw(viewer.getPosition().yaw) / DEG).toFixed(2));
      q.set('pitch', (viewer.getPosition().pitch / DEG).toFixed(2));
      q.set('zoom', viewer.getZoomLevel().toFixed(1));
      if (dynamic.range()[1] > dynamic.range()[0]) q.set('t', dynamic.time().toFixed(1));
      const layer = watch.currentLayer();
      if (layer) q.set('layer', layer);
      history.replaceState(null, '', `${location.pathname}?${q.toString()}`);
    }, 300);
  }
  viewer.addEventListener(psvEvents.PositionUpdatedEvent.type, followInUrl);
  viewer.addEventListener(psvEvents.ZoomUpdatedEvent.type, followInUrl);

  // an honest zoom: never finer than the data under the view's centre (the tiles' finest
  // level, or a zoom spot's best level there), one screen pixel per pixel of it at most
  function capZoom(): void {
    const m = current.manifest;
    const finest = zoom.finestScale() * m.panorama.focal_px; // data pixels per radian
    const maxFov = viewer.config.maxFov ?? 90;
    const cap = Math.min(maxFov - 0.01, ((viewer.state.size.height / finest) * 180) / Math.PI);
    if (Math.abs(cap - (viewer.config.minFov ?? 0)) < 1e-3 * cap) return;
    const fov = viewer.state.vFov;
    viewer.setOption('minFov', cap);
    // the zoom level is a fraction of the range: keep the field of view (or the cap)
    rezoom(viewer.dataHelper.fovToZoomLevel(Math.max(fov, cap)));
  }

  /** Zoom to ``z`` even when it is the level already set (PSV recomputes the field of
   * view from the level only when the level changes: a new limit needs that). */
  function rezoom(z: number): void {
    viewer.zoom(z > 50 ? z - 0.01 : z + 0.01);
    viewer.zoom(z);
  }
  viewer.addEventListener(psvEvents.PositionUpdatedEvent.type, capZoom);
  viewer.addEventListener(psvEvents.SizeUpdatedEvent.type, capZoom);
  tour.addEventListener('node-changed', followInUrl);

  viewer.addEventListener(psvEvents.ReadyEvent.type, () => {
    requestAnimationFrame(() => {
      firstViewAt = performance.now();
      firstViewMs = firstViewAt - t0;
      document.getElementById('loading')!.hidden = true;
    });
  }, { once: true });

  tour.addEventListener('node-changed', (e) => {
    media.close(); // a clip belongs to the panorama it was opened in
    const id = (e as unknown as { node: VirtualTourNode }).node.id;
    const p = loaded.get(id);
    if (p) enter(p);
  });

  // hot spots and zoom spots reachable with the keyboard: Tab focuses them, Enter or Space
  // opens them as a click does (their elements are PSV's, made again on each change)
  markers.addEventListener('set-markers', (e) => {
    const list = (e as unknown as { markers: { domElement?: Element; config: { data?: Record<string, unknown> } }[] }).markers;
    for (const m of list) {
      const data = m.config.data ?? {};
      const el = m.domElement;
      if (!el || (el as HTMLElement).dataset?.dmpFocus) continue;
      if (data.kind === 'hotspot') {
        const h = data.hotspot as Hotspot;
        focusable(el, `${HOTSPOT_WORD[h.kind] ?? 'Hot spot'}: ${h.title ?? h.id}`, () => activate(h));
      } else if (data.kind === 'zoom') {
        focusable(el, `Zoom into spot ${String(data.spot)}`, () => zoom.open(data.spot as number));
      } else if (data.kind === 'change') {
        focusable(el, String(data.label), () => watch.activate(data.event as number));
      }
    }
  });

  markers.addEventListener('select-marker', (e) => {
    const m = (e as unknown as { marker: { id: string; data?: Record<string, unknown> } }).marker;
    const data = m.data ?? {};
    if (data.kind === 'hotspot') activate(data.hotspot as Hotspot);
    else if (data.kind === 'zoom') zoom.open(data.spot as number);
    else if (data.kind === 'sprite') dynamic.follow(data.track as number);
    else if (data.kind === 'change') watch.activate(data.event as number);
  });

  function activate(h: Hotspot): void {
    if (h.kind === 'link') {
      if (!isHttpUrl(h.url)) return;
      log({ type: 'link', id: h.id, url: h.url });
      window.open(h.url, '_blank', 'noopener,noreferrer');
    } else if (h.kind === 'media') {
      const src = isHttpUrl(h.media) ? h.media : bundleFile(current.site.bundle, h.media);
      if (!src) return;
      media.show(h, src);
    } else if (h.kind === 'travel') {
      if (!h.target || !loaded.has(h.target)) return;
      log({ type: 'travel', id: h.id, target: h.target });
      const yaw = typeof h.target_yaw_deg === 'number' ? h.target_yaw_deg : null;
      arrivalYawSet = yaw !== null;
      void tour.setCurrentNode(h.target, yaw === null ? {} : { rotateTo: { yaw: psvYaw(yaw * DEG), pitch: 0 } });
    }
  }

  // the test hook (and a small console API): viewer state in the bundle's conventions
  const hook = {
    get ready() {
      return firstViewMs !== null;
    },
    get firstViewMs() {
      return firstViewMs;
    },
    get firstViewAt() {
      return firstViewAt;
    },
    errors,
    problems,
    events: eventLog,
    viewer,
    current: () => current.site.id,
    yawDeg: () => (fromPsvYaw(viewer.getPosition().yaw) / DEG),
    pitchDeg: () => viewer.getPosition().pitch / DEG,
    zoom: () => viewer.getZoomLevel(),
    vFovDeg: () => viewer.state.vFov,
    rotateTo: (yawDeg: number, pitchDeg = 0) => viewer.rotate({ yaw: psvYaw(yawDeg * DEG), pitch: pitchDeg * DEG }),
    mapCenter: () => (map ? ((map as unknown as { config: { center?: { x: number; y: number } } }).config.center ?? null) : null),
    /** page pixel of a panorama pixel of the current bundle (null when not in view) */
    screenOfPano: (x: number, y: number) => {
      const s = panoToSpherical(current.manifest, x, y);
      const v = viewer.dataHelper.sphericalCoordsToViewerCoords(s);
      const r = container.getBoundingClientRect();
      return v ? { x: r.left + v.x, y: r.top + v.y } : null;
    },
    dynamic,
    watch,
    zoomSpots: zoom,
    edges,
    media,
    info,
    goto: (id: string) => tour.setCurrentNode(id),
  };
  (window as unknown as { dmpano: unknown }).dmpano = hook;
}

/** A view named by the page's URL: ``?pano=ID&yaw=DEG&pitch=DEG&zoom=0-100&t=FRAME&layer=``
 * (or the same after ``#``): yaw and pitch in the bundle's degrees, PSV's zoom level, the
 * moving objects' time as a frame number (an input frame of the bundle, or of the watched
 * video in the Watch layer), the layer (``watch`` or ``bundle``). Missing or non-finite
 * values are null. */
function readViewLink(): {
  pano: string | null;
  yaw: number | null;
  pitch: number | null;
  zoom: number | null;
  t: number | null;
  layer: Layer | null;
} {
  const q = new URLSearchParams(location.search);
  const h = new URLSearchParams(location.hash.slice(1));
  const get = (k: string) => q.get(k) ?? h.get(k);
  const num = (k: string, lo: number, hi: number) => {
    const v = get(k);
    const x = v === null || v.trim() === '' ? NaN : Number(v);
    return Number.isFinite(x) ? Math.min(hi, Math.max(lo, x)) : null;
  };
  return {
    pano: get('pano'),
    yaw: num('yaw', -1e6, 1e6),
    pitch: num('pitch', -90, 90),
    zoom: num('zoom', 0, 100),
    t: num('t', 0, 1e9),
    layer: get('layer') === 'bundle' ? 'bundle' : get('layer') === 'watch' ? 'watch' : null,
  };
}

function plural(n: number, what: string): string {
  return `${n} ${what}${n === 1 ? '' : 's'}`;
}

/** The build's summary of the panorama shown (frames, span, focal length, date) and a link
 * to its build report, in a panel the navbar's "i" button opens and closes. */
class InfoPanel {
  private current: Loaded | null = null;
  private renders = 0; // a report check answering after a newer render is dropped
  /** the report's URL once it is known to be there (null: none, or not checked yet) */
  reportUrl: string | null = null;
  constructor(private readonly panel: HTMLElement) {}

  setPanorama(p: Loaded): void {
    this.current = p;
    this.reportUrl = null;
    if (!this.panel.hidden) this.render();
  }

  toggle(): void {
    if (this.panel.hidden) this.render();
    else this.panel.hidden = true;
  }

  isOpen(): boolean {
    return !this.panel.hidden;
  }

  private render(): void {
    const p = this.current;
    if (!p) return;
    const m = p.manifest;
    const span = m.panorama.wraps ? 'a closed 360° turn' : `a partial pan of ${m.panorama.span_deg.toFixed(0)}°`;
    const lines = [
      `${m.frames.length} frames, ${span}`,
      `panorama ${m.panorama.width} × ${m.panorama.height} px, focal length ${m.panorama.focal_px.toFixed(0)} px`,
      `${plural(m.objects.tracks.length, 'moving object')}, ${plural(m.zoom_spots.length, 'zoom spot')}`,
    ];
    if (m.build?.created) lines.push(`built ${m.build.created}${m.build.dmpano_version ? ` by dmpano ${m.build.dmpano_version}` : ''}`);
    const title = document.createElement('div');
    title.className = 'dmp-info-title';
    title.textContent = p.site.title ?? p.site.id;
    const close = document.createElement('button');
    close.textContent = '×';
    close.title = 'Close';
    close.setAttribute('aria-label', 'Close');
    close.addEventListener('click', () => (this.panel.hidden = true));
    const list = document.createElement('ul');
    for (const text of lines) {
      const li = document.createElement('li');
      li.textContent = text;
      list.append(li);
    }
    this.panel.replaceChildren(close, title, list);
    this.panel.hidden = false;
    // the report is linked only once it is known to be there (old bundles have none)
    const url = bundleFile(p.site.bundle, 'report.html');
    if (!url) return;
    const render = ++this.renders;
    fetch(url, { method: 'HEAD' })
      .then((r) => {
        if (!r.ok || render !== this.renders || this.panel.hidden) return;
        const a = document.createElement('a');
        a.href = url;
        a.target = '_blank';
        a.rel = 'noopener';
        a.textContent = 'Build report';
        this.panel.append(a);
        this.reportUrl = url;
      })
      .catch(() => undefined);
  }
}

/** The media hot spot's player: an <audio> or <video> element in a closable panel. */
class MediaPanel {
  element: HTMLMediaElement | null = null;
  constructor(
    private readonly panel: HTMLElement,
    private readonly log: (e: Record<string, unknown>) => void,
  ) {}

  show(h: Hotspot, src: string): void {
    this.close();
    const title = document.createElement('div');
    title.className = 'dmp-media-title';
    title.textContent = h.title ?? h.id;
    const close = document.createElement('button');
    close.textContent = '×';
    close.title = 'Close';
    close.addEventListener('click', () => this.close());
    const el = document.createElement(h.media_type === 'video' ? 'video' : 'audio');
    el.controls = true;
    el.src = src;
    el.addEventListener('playing', () => this.log({ type: 'media-playing', id: h.id }));
    this.panel.replaceChildren(close, title, el);
    this.panel.hidden = false;
    this.element = el;
    this.log({ type: 'media', id: h.id, src });
    el.play().catch((err) => this.log({ type: 'media-error', id: h.id, error: String(err) }));
  }

  close(): void {
    this.element?.pause();
    this.element = null;
    this.panel.replaceChildren();
    this.panel.hidden = true;
  }
}

async function boot(): Promise<void> {
  window.addEventListener('error', (e) => errors.push(String(e.message)));
  try {
    const site = await fetchJson<SiteDoc>('site.json');
    const loaded = new Map<string, Loaded>();
    const watches = new Map<string, WatchDoc>();
    await Promise.all([
      ...site.panoramas.map(async (sp) => {
        const manifest = await fetchJson<Manifest>(sp.bundle + 'manifest.json');
        loaded.set(sp.id, { site: sp, manifest });
      }),
      ...site.panoramas
        .filter((sp) => typeof sp.events === 'string' && /^[A-Za-z0-9_-]+\/$/.test(sp.events))
        .map(async (sp) => {
          // the panorama shows without its watch (a banner says why)
          try {
            watches.set(sp.id, await fetchJson<WatchDoc>(sp.events + 'events.json'));
          } catch (err) {
            if (!(err instanceof LoadError)) throw err;
            problems.add(err.file, err.detail, REWATCH);
          }
        }),
    ]);
    main(site, loaded, watches);
  } catch (err) {
    errors.push(String(err));
    if (err instanceof LoadError) {
      // the site's own file, or a bundle's
      const fix = err.file === 'site.json' ? REEXPORT : REBUILD;
      problems.stop(`Could not read (${err.detail}):`, err.file, fix);
    } else {
      problems.stop(err instanceof Error ? err.message : String(err), null, REBUILD);
    }
  }
}

void boot();
