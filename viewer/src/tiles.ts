/**
 * Seam-free tiles: each tile image of a dmpano bundle holds ``padding`` pixels of its
 * neighbours around its own (see dmpano.multires.tiles). PSV's tiles adapter maps a tile's
 * faces to the whole image, UV 0..1; here those UVs are moved in to the tile's own pixels,
 * so that the texture sampler interpolates across a tile's border from real neighbouring
 * pixels, where it would clamp to the edge pixel and draw a line at every border.
 */

interface Group {
  start: number;
  count: number;
  materialIndex?: number;
}

interface TileTask {
  config: { colSize: number; rowSize: number; padding?: number };
}

interface AdapterInternals {
  state: {
    geom: { groups: Group[]; getAttribute(name: string): UvAttribute };
    materials: unknown[];
  };
  __swapMaterial(tile: TileTask, material: unknown, isError: boolean): void;
}

interface UvAttribute {
  getX(i: number): number;
  getY(i: number): number;
  setXY(i: number, x: number, y: number): void;
  needsUpdate: boolean;
}

/** Where UV ``u`` of a tile of ``size`` pixels falls in its image padded by ``pad``. */
export function paddedUv(u: number, size: number, pad: number): number {
  return (pad + u * size) / (size + 2 * pad);
}

/** Make ``adapter`` (PSV's equirectangular tiles adapter) read the padded tile images of
 * the levels that declare a ``padding``. Levels without one are drawn as PSV draws them. */
export function padTiles(adapter: unknown): void {
  const a = adapter as AdapterInternals;
  const swap = a.__swapMaterial;
  if (typeof swap !== 'function') return; // another PSV: the tiles show, with seams
  a.__swapMaterial = function (this: AdapterInternals, tile, material, isError) {
    swap.call(this, tile, material, isError);
    const pad = tile.config.padding ?? 0;
    if (isError || pad <= 0) return;
    // the faces this call gave the new material (each load makes its own material, so
    // these are exactly the faces whose UVs PSV has just set to 0..1)
    const uvs = this.state.geom.getAttribute('uv');
    const cs = tile.config.colSize;
    const rs = tile.config.rowSize;
    for (const g of this.state.geom.groups) {
      if (g.materialIndex === undefined || this.state.materials[g.materialIndex] !== material) continue;
      for (let i = g.start; i < g.start + g.count; i++) {
        uvs.setXY(i, paddedUv(uvs.getX(i), cs, pad), paddedUv(uvs.getY(i), rs, pad));
      }
    }
    uvs.needsUpdate = true;
  };
}
