// Arrows at the screen's edges toward what is out of view: the moving objects shown now
// and the zoom spots. From the opening view none may be in sight, and Play would show
// nothing; an arrow says where to look, and a click (or Enter) turns the view there.

import { events as psvEvents, type Viewer } from '@photo-sphere-viewer/core';

import type { Spherical } from './model';

export interface EdgeTarget {
  key: string;
  label: string;
  position: Spherical; // PSV's yaw and pitch
  go: () => void;
}

/** The signed yaw from ``from`` to ``to`` in (-pi, pi]. */
function yawDelta(from: number, to: number): number {
  const d = (((to - from) % (2 * Math.PI)) + 3 * Math.PI) % (2 * Math.PI) - Math.PI;
  return d === -Math.PI ? Math.PI : d;
}

export class EdgeArrows {
  private readonly buttons = new Map<string, HTMLButtonElement>();
  /** each arrow's action as of the last update (an object moves on) */
  private readonly actions = new Map<string, () => void>();

  constructor(
    private readonly viewer: Viewer,
    private readonly layer: HTMLElement,
    private readonly targets: () => EdgeTarget[],
  ) {
    const refresh = () => this.update();
    viewer.addEventListener(psvEvents.PositionUpdatedEvent.type, refresh);
    viewer.addEventListener(psvEvents.ZoomUpdatedEvent.type, refresh);
    viewer.addEventListener(psvEvents.SizeUpdatedEvent.type, refresh);
    // the objects move while the view stands still
    window.setInterval(refresh, 250);
  }

  /** Place one arrow per target out of view, on the side it is nearer. */
  update(): void {
    const view = this.viewer.getPosition();
    const half = ((this.viewer.state.hFov * Math.PI) / 180) * 0.5;
    const keep = new Set<string>();
    const height = this.layer.clientHeight || 1;
    for (const t of this.targets()) {
      const d = yawDelta(view.yaw, t.position.yaw);
      if (Math.abs(d) < half * 0.95) continue; // on screen
      keep.add(t.key);
      let b = this.buttons.get(t.key);
      if (!b) {
        b = document.createElement('button');
        b.type = 'button';
        b.className = 'dmp-edge';
        const key = t.key;
        b.addEventListener('click', () => this.actions.get(key)?.());
        this.buttons.set(t.key, b);
        this.layer.append(b);
      }
      this.actions.set(t.key, t.go);
      const left = d < 0;
      const deg = Math.round((Math.abs(d) * 180) / Math.PI);
      b.textContent = left ? `◀ ${t.label}` : `${t.label} ▶`;
      b.setAttribute('aria-label', `${t.label}, ${deg}° to the ${left ? 'left' : 'right'}: turn to it`);
      b.classList.toggle('dmp-edge-left', left);
      b.classList.toggle('dmp-edge-right', !left);
      // up or down the edge as the target is above or below the view's centre
      const vHalf = ((this.viewer.state.vFov * Math.PI) / 180) * 0.5;
      const f = Math.max(-1, Math.min(1, (view.pitch - t.position.pitch) / vHalf));
      // (below the timeline, above the map and the navbar)
      b.dataset.top = String(50 + ((f + 1) / 2) * Math.max(0, height - 340));
    }
    // arrows on one side never overlap: each at least a button's height below the last
    for (const side of ['dmp-edge-left', 'dmp-edge-right']) {
      let next = -Infinity;
      const column = [...this.buttons.entries()]
        .filter(([key, b]) => keep.has(key) && b.classList.contains(side))
        .map(([, b]) => b)
        .sort((a, b) => Number(a.dataset.top) - Number(b.dataset.top));
      for (const b of column) {
        const top = Math.max(Number(b.dataset.top), next);
        b.style.top = `${Math.round(top)}px`;
        next = top + 34;
      }
    }
    for (const [key, b] of this.buttons) {
      if (!keep.has(key)) {
        b.remove();
        this.buttons.delete(key);
        this.actions.delete(key);
      }
    }
  }

  /** The arrows shown (the test hook): key, text and side. */
  shown(): { key: string; text: string; side: 'left' | 'right' }[] {
    return [...this.buttons.entries()].map(([key, b]) => ({
      key,
      text: b.textContent ?? '',
      side: b.classList.contains('dmp-edge-left') ? 'left' : 'right',
    }));
  }
}
