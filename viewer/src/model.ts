// Types of site.json and of the parts of a bundle manifest the viewer reads, and the
// mapping from panorama pixels to the viewer's spherical coordinates.
//
// Panorama pixels (x, y): origin at the centre of the top-left pixel, x right, y down.
// Bundle yaw: a 360° panorama's column x looks at 2π(x + 0.5)/W; a partial one's at
// (x + 0.5)/focal_px from its left edge. Row y is at latitude -atan((y - horizon)/focal)
// (up positive). The tile spheres (dmpano.multires.tiles) use the same yaw origin; Photo
// Sphere Viewer puts texture column u·width at yaw 2πu + π, hence PSV yaw = bundle yaw + π.

export type Rect = [number, number, number, number];
export type XY = [number, number];

export interface TileLevel {
  width: number;
  cols: number;
  rows: number;
  tile_size: number;
  /** sphere pixels each tile image holds beyond its own on every side (absent: 0) */
  padding?: number;
  col_range: [number, number];
  row_range: [number, number];
}

export interface Tiles {
  base_url: string;
  tile_pattern: string;
  pitch_range_deg: [number, number];
  yaw_range_deg: [number, number] | null;
  base: {
    image: string;
    full_width: number;
    full_height: number;
    cropped_x: number;
    cropped_y: number;
    cropped_width: number;
    cropped_height: number;
  };
  levels: TileLevel[];
}

export interface TrackFrame {
  index: number;
  sprite: string;
  panorama_xy: XY;
  panorama_bbox: Rect;
}

/** A zoom level as the viewer lays it (dmpano.multires.view): a levelled gnomonic image
 * centred on the tangent point (yaw in the bundle's convention, pitch up), spanning
 * ``[-a, a] x [-b, b]`` of the unit tangent plane, with alpha. */
export interface LevelView {
  image: string;
  width: number;
  height: number;
  yaw_deg: number;
  pitch_deg: number;
  half_extent: [number, number];
  gain: [number, number, number];
}

export interface ZoomLevel {
  frame: number;
  scale: number;
  image: string;
  width: number;
  height: number;
  rect_in_panorama: Rect;
  view?: LevelView;
}

export interface ZoomSpot {
  id: number;
  panorama_rect: Rect;
  levels: ZoomLevel[];
}

export interface Manifest {
  source: { fps: number };
  frames: { index: number; status?: string }[];
  panorama: {
    width: number;
    height: number;
    wraps: boolean;
    span_deg: number;
    focal_px: number;
    horizon_row: number;
    tiles: Tiles | null;
  };
  objects: { tracks: { id: number; frames: TrackFrame[] }[] };
  zoom_spots: ZoomSpot[];
  build?: { created?: string; dmpano_version?: string };
}

export interface Hotspot {
  id: string;
  kind: 'link' | 'media' | 'travel';
  panorama_xy: XY;
  title?: string;
  description?: string;
  url?: string;
  media?: string;
  media_type?: 'audio' | 'video';
  target?: string;
  target_yaw_deg?: number;
}

export interface SitePanorama {
  id: string;
  bundle: string;
  title?: string;
  map_xy?: XY | null;
  hotspots: Hotspot[];
  /** the URL folder of a watch's events shown on this panorama (dmpano view --events) */
  events?: string;
}

export interface SiteDoc {
  title?: string;
  start: string;
  map: { image: string; width: number; height: number } | null;
  panoramas: SitePanorama[];
  links: {
    from: string;
    to: string;
    yaw_deg: number;
    target_yaw_deg?: number | null;
  }[];
}

export interface Spherical {
  yaw: number;
  pitch: number;
}

const TWO_PI = 2 * Math.PI;

export function wrapAngle(a: number): number {
  return ((a % TWO_PI) + TWO_PI) % TWO_PI;
}

/** Bundle yaw (radians) of panorama column x. */
export function bundleYaw(m: Manifest, x: number): number {
  const p = m.panorama;
  return p.wraps ? (TWO_PI * (x + 0.5)) / p.width : (x + 0.5) / p.focal_px;
}

/** Viewer (PSV) yaw of a bundle yaw. */
export function psvYaw(bundleYawRad: number): number {
  return wrapAngle(bundleYawRad + Math.PI);
}

/** Bundle yaw (radians, [0, 2π)) of a viewer yaw. */
export function fromPsvYaw(yaw: number): number {
  return wrapAngle(yaw - Math.PI);
}

/** Viewer coordinates of panorama pixel (x, y). */
export function panoToSpherical(m: Manifest, x: number, y: number): Spherical {
  const p = m.panorama;
  return {
    yaw: psvYaw(bundleYaw(m, x)),
    pitch: -Math.atan((y - p.horizon_row) / p.focal_px),
  };
}

/** Panorama pixel of viewer coordinates (the inverse of panoToSpherical). */
export function sphericalToPano(m: Manifest, s: Spherical): XY {
  const p = m.panorama;
  const b = fromPsvYaw(s.yaw);
  const x = p.wraps ? (b * p.width) / TWO_PI - 0.5 : b * p.focal_px - 0.5;
  return [x, p.horizon_row - p.focal_px * Math.tan(s.pitch)];
}

/** The four corners of a panorama rectangle, clockwise from top-left (imageLayer order). */
export function rectCorners(m: Manifest, r: Rect): [Spherical, Spherical, Spherical, Spherical] {
  const [x0, y0, x1, y1] = r;
  return [
    panoToSpherical(m, x0, y0),
    panoToSpherical(m, x1, y0),
    panoToSpherical(m, x1, y1),
    panoToSpherical(m, x0, y1),
  ];
}

/** The viewer positions of a level view's corners (top left, top right, bottom right,
 * bottom left): the tangent point plus or minus the half extents along east and down.
 * All four are the same distance from the sphere's centre, so the planar quad between
 * them shows each pixel of the view in its own direction. */
export function viewCorners(v: LevelView): [Spherical, Spherical, Spherical, Spherical] {
  const yaw = (v.yaw_deg * Math.PI) / 180;
  const pitch = (v.pitch_deg * Math.PI) / 180;
  // x right, y down, z forward at yaw 0 (as in dmpano.multires.view)
  const c = [Math.cos(pitch) * Math.sin(yaw), -Math.sin(pitch), Math.cos(pitch) * Math.cos(yaw)];
  const e = [Math.cos(yaw), 0, -Math.sin(yaw)];
  const n = [c[1] * e[2] - c[2] * e[1], c[2] * e[0] - c[0] * e[2], c[0] * e[1] - c[1] * e[0]];
  const [a, b] = v.half_extent;
  const at = (u: number, w: number): Spherical => {
    const d = [0, 1, 2].map((i) => c[i] + u * e[i] + w * n[i]);
    const bundle = Math.atan2(d[0], d[2]);
    return { yaw: psvYaw(bundle), pitch: -Math.atan2(d[1], Math.hypot(d[0], d[2])) };
  };
  return [at(-a, -b), at(a, -b), at(a, b), at(-a, b)];
}

/** Angle (radians) between two viewer positions. */
export function angleBetween(p: Spherical, q: Spherical): number {
  const cos = Math.sin(p.pitch) * Math.sin(q.pitch) + Math.cos(p.pitch) * Math.cos(q.pitch) * Math.cos(p.yaw - q.yaw);
  return Math.acos(Math.min(1, Math.max(-1, cos)));
}

/** Text as HTML (PSV renders names, captions and tooltips as HTML). */
export function escapeHtml(s: unknown): string {
  return String(s ?? '').replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

/** Whether a URL is an absolute http(s) URL (nothing else is ever opened). */
export function isHttpUrl(u: unknown): u is string {
  if (typeof u !== 'string') return false;
  try {
    const url = new URL(u);
    return (url.protocol === 'http:' || url.protocol === 'https:') && url.host !== '';
  } catch {
    return false;
  }
}

/** A bundle-relative file path (no '..', not absolute), as a URL under the bundle. */
export function bundleFile(bundle: string, rel: unknown): string | null {
  if (typeof rel !== 'string' || rel === '' || rel.includes('\\') || rel.startsWith('/')) {
    return null;
  }
  const parts = rel.split('/');
  if (parts.some((p) => p === '' || p === '.' || p === '..') || /^[a-z][a-z0-9+.-]*:/i.test(rel)) {
    return null;
  }
  return bundle + parts.map(encodeURIComponent).join('/');
}

/** Remove a marker if it still exists (the virtual tour clears all markers on a move). */
export function removeMarker(
  markers: { getMarkers(): { id: string }[]; removeMarker(id: string, render?: boolean): void },
  id: string,
  render = true,
): void {
  if (markers.getMarkers().some((m) => m.id === id)) markers.removeMarker(id, render);
}
