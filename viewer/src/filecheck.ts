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
  };
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', say);
  else say();
}
