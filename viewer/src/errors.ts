// What the viewer cannot show, said in one place: an overlay naming the file and the fix.
// A missing site.json, manifest or base image stops the page (the overlay covers it); a
// missing tile, sprite or zoom image does not (a banner lists them, the rest plays on).

/** A file that could not be loaded: its URL and why (``HTTP 404``, ``not valid JSON``). */
export class LoadError extends Error {
  constructor(
    readonly file: string,
    readonly detail: string,
  ) {
    super(`${file}: ${detail}`);
    this.name = 'LoadError';
  }
}

/** Fetch and parse a JSON file; a failure is a :class:`LoadError` naming it. */
export async function fetchJson<T>(url: string): Promise<T> {
  let r: Response;
  try {
    r = await fetch(url);
  } catch (err) {
    throw new LoadError(url, `the server does not answer (${String(err)})`);
  }
  if (!r.ok) throw new LoadError(url, `HTTP ${r.status}${r.statusText ? ' ' + r.statusText : ''}`);
  const text = await r.text();
  try {
    return JSON.parse(text) as T;
  } catch (err) {
    throw new LoadError(url, `not valid JSON (${err instanceof Error ? err.message : String(err)})`);
  }
}

/** ``HTTP 404`` for three.js's loader errors (``fetch for "URL" responded with 404``),
 * the message otherwise. */
export function loadDetail(err: unknown): string {
  const status = (err as { response?: { status?: number } } | null)?.response?.status;
  if (typeof status === 'number') return `HTTP ${status}`;
  const m = /responded with (\d{3})/.exec(String(err));
  return m ? `HTTP ${m[1]}` : String(err instanceof Error ? err.message : err);
}

/** Why the image at ``url`` did not load. An ``<img>`` says only that it failed: ask the
 * server (``HEAD``) whether the file is missing or there but not an image. */
export async function whyNotLoaded(url: string, err: unknown): Promise<string> {
  const known = loadDetail(err);
  if (known.startsWith('HTTP ')) return known;
  try {
    const r = await fetch(url, { method: 'HEAD', cache: 'no-store' });
    return r.ok ? 'not an image the browser can decode' : `HTTP ${r.status}`;
  } catch {
    return 'the server does not answer';
  }
}

export function isAbort(err: unknown): boolean {
  return (err as { name?: string } | null)?.name === 'AbortError';
}

/** The fix for a bundle whose files are missing or damaged. */
export const REBUILD =
  'The bundle is incomplete or damaged: build it again with `dmpano build`, then show it ' +
  'with `dmpano view` or `dmpano export` (both check every file the manifest names).';

/** The fix when the site's own files are missing (a partial copy of an export). */
export const REEXPORT =
  'Copy the whole folder written by `dmpano export` (or run `dmpano view BUNDLE`), and ' +
  'open its top level from a web server.';

/** The fix for a watch's events folder whose files are missing (a crop, events.json). */
export const REWATCH =
  "The watch's events folder is incomplete: write it again with `dmpano watch BUNDLE VIDEO " +
  '-o EVENTS_DIR`, then show it with `dmpano view BUNDLE --events EVENTS_DIR` or ' +
  '`dmpano export`.';

export interface Fatal {
  message: string;
  file: string | null;
  fix: string;
}

export interface Missing {
  file: string;
  detail: string;
  /** what to do about it (the banner says the first one's) */
  fix: string;
}

/** The error overlay (``#error``) and the banner of missing files; its state is the test
 * hook's ``problems``. */
export class Problems {
  fatal: Fatal | null = null;
  readonly missing: Missing[] = [];
  private readonly seen = new Set<string>();
  private dismissed = false;

  constructor(private readonly el: HTMLElement) {}

  /** Stop the page: nothing can be shown. The first call wins (it is the cause). */
  stop(message: string, file: string | null, fix: string): void {
    if (this.fatal) return;
    this.fatal = { message, file, fix };
    const box = div('dmp-error-box');
    const h = document.createElement('h2');
    h.textContent = 'This panorama cannot be shown';
    const what = document.createElement('p');
    what.append(message);
    if (file) what.append(' ', code(file));
    const how = document.createElement('p');
    how.append(...withCode(fix));
    box.append(h, what, how);
    document.getElementById('loading')?.setAttribute('hidden', ''); // nothing more comes
    this.el.className = 'dmp-error-fatal';
    this.el.replaceChildren(box);
    this.el.hidden = false;
  }

  /** A file that did not load while the rest plays on (listed once per URL). */
  add(file: string, detail: string, fix: string = REBUILD): void {
    if (this.seen.has(file)) return;
    this.seen.add(file);
    this.missing.push({ file, detail, fix });
    if (this.fatal || this.dismissed) return;
    const first = this.missing[0];
    const n = this.missing.length;
    const text = document.createElement('p');
    text.append(
      `${n === 1 ? 'A file' : `${n} files`} of this panorama could not be loaded: `,
      code(first.file),
      ` (${first.detail})${n > 1 ? ' and others' : ''}. `,
      ...withCode(first.fix),
    );
    const close = document.createElement('button');
    close.type = 'button';
    close.className = 'dmp-error-close';
    close.textContent = '×';
    close.setAttribute('aria-label', 'Dismiss');
    close.addEventListener('click', () => {
      this.dismissed = true;
      this.el.hidden = true;
    });
    this.el.className = 'dmp-error-banner';
    this.el.replaceChildren(text, close);
    this.el.hidden = false;
  }

  /** A file that did not load, listed with why (see :func:`whyNotLoaded`). */
  addFailed(url: string, err: unknown, fix: string = REBUILD): void {
    void whyNotLoaded(url, err).then((why) => this.add(url, why, fix));
  }

  state(): { fatal: Fatal | null; missing: Missing[]; text: string } {
    return { fatal: this.fatal, missing: [...this.missing], text: this.el.hidden ? '' : (this.el.textContent ?? '') };
  }
}

function div(cls: string): HTMLDivElement {
  const d = document.createElement('div');
  d.className = cls;
  return d;
}

/** ``text`` as nodes, its `backquoted` parts as code. */
function withCode(text: string): (string | HTMLElement)[] {
  return text.split('`').map((part, i) => (i % 2 ? code(part) : part));
}

function code(text: string): HTMLElement {
  const c = document.createElement('code');
  c.textContent = text;
  return c;
}
