// A classic script that runs before the viewer's module: a page opened from the disk
// (file://) cannot load its module script, and would stay black without a word; it says
// how to open the page instead.
if (location.protocol === 'file:') {
  const say = (): void => {
    const el = document.getElementById('title');
    if (el) {
      el.textContent =
        'This viewer must be served over HTTP, not opened as a file. In this folder run ' +
        '`python3 -m http.server` (or any static web server) and open the address it ' +
        'prints; or run `dmpano view` on the bundle or tour it was exported from.';
    }
    document.body.classList.add('dmp-file-url');
    document.getElementById('loading')?.setAttribute('hidden', ''); // it would never end
  };
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', say);
  else say();
}

// the viewer's own script or style not loaded (a partial copy of an export, a server that
// refuses .js): say so instead of a loading screen that never ends
window.addEventListener(
  'error',
  (e) => {
    const el = e.target as HTMLElement | null;
    if (!el || (el.tagName !== 'SCRIPT' && el.tagName !== 'LINK')) return;
    const file = el.getAttribute('src') ?? el.getAttribute('href') ?? '?';
    const title = document.getElementById('title');
    if (title) {
      title.textContent =
        `The viewer's file ${file} could not be loaded. Copy the whole folder written by ` +
        '`dmpano export` (or run `dmpano view` on the bundle or tour), and open its top level ' +
        'from a web server.';
    }
    document.body.classList.add('dmp-file-url');
    document.getElementById('loading')?.setAttribute('hidden', '');
  },
  true,
);
