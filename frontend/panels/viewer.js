// The viser 3D view in an iframe. Its address comes from /api/status (viser_url): viser may
// have moved to another port, and after a backend restart the port can change again.
//
// Focus: keys typed while the iframe has the focus go to the iframe's document (another
// origin), where the e-stop key cannot be heard. So when the iframe takes the focus, the page
// takes it back at once; mouse orbiting in the 3D view still works (it needs no focus).
//
// The view can be hidden (remembered in this browser). Without a GPU, WebGL renders in
// software (SwiftShader, llvmpipe): the 3D view then eats the CPU of this page's renderer,
// and the whole dashboard, e-stop key included, reacts late (seconds, measured headless).
// So with software rendering the view starts hidden unless the operator asked for it; it
// can always be opened in a window of its own.

const SHOW_KEY = "countersteer.view3d";

// The 3D view on another *site* than the page: 127.0.0.1 and localhost are the same machine but
// different sites, so the browser's site isolation puts viser's WebGL in a renderer process of
// its own. On one site (only the port differs) it shares this page's main thread, and software
// WebGL then delays everything here, the e-stop's feedback included (measured: 0.1-0.5 s, once
// 26 s while viser loaded; bench/results/dashboard.md).
export function crossSiteUrl(url, pageHost = location.hostname) {
  try {
    const u = new URL(url);
    const loopback = { "127.0.0.1": "localhost", localhost: "127.0.0.1" };
    if (u.hostname === pageHost && loopback[u.hostname]) u.hostname = loopback[u.hostname];
    return u.toString().replace(/\/$/, "");
  } catch {
    return url;
  }
}

// Under software WebGL the view renders at half the pixel ratio (viser's fixedDpr: a quarter of
// the pixels to rasterize on the CPU), and viser's adaptive resolution is off: every frame it
// draws is CPU time (and GPU-process time, which the dashboard's own frames wait for) that the
// e-stop's feedback needs (bench/results/dashboard.md).
export const SOFTWARE_DPR = 0.5;

export function viewUrl(url, software) {
  if (!software) return url;
  try {
    const u = new URL(url);
    u.searchParams.set("fixedDpr", String(SOFTWARE_DPR));
    return u.toString();
  } catch {
    return url;
  }
}

export function softwareRendering() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return true;
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    gl.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|softpipe|software|basic render/i.test(renderer);
  } catch {
    return true;
  }
}

export class ViewerPanel {
  constructor(root, { ownWindow = false } = {}) {
    this.root = root;
    this.ownWindow = ownWindow; // this page is the 3D view's own window (/?view=3d)
    this.url = null;
    this.frame = document.getElementById("viser-frame");
    this.note = document.getElementById("viser-note");
    this.toggle = document.getElementById("viser-show");
    this.link = document.getElementById("viser-open");
    const pref = localStorage.getItem(SHOW_KEY);
    this.software = softwareRendering();
    this.toggle.checked = ownWindow || (pref ? pref === "on" : !this.software);
    this.toggle.addEventListener("change", () => {
      localStorage.setItem(SHOW_KEY, this.toggle.checked ? "on" : "off");
      this.render();
    });
    // Three ways the iframe can get the focus (a click, a script, Tab): the window's blur,
    // the iframe's focus event, and, as a catch-all, a check every 100 ms.
    const reclaim = () => setTimeout(() => this.reclaimFocus(), 0);
    window.addEventListener("blur", reclaim);
    this.frame.addEventListener("focus", reclaim);
    setInterval(() => this.reclaimFocus(), 100);
  }

  reclaimFocus() {
    if (document.activeElement === this.frame) {
      this.frame.blur();
      document.getElementById("app").focus({ preventScroll: true });
    }
  }

  update(status) {
    const url = status.viser_url ? viewUrl(crossSiteUrl(status.viser_url), this.software) : null;
    if (url === this.url) return;
    this.url = url;
    this.render();
  }

  render() {
    const show = this.toggle.checked && this.url;
    // "its own window" is this page in its 3D layout, never a bare viser tab: that one has no
    // e-stop and holds no operator lease (docs/dashboard.md "Operator lease")
    this.link.hidden = !this.url || this.ownWindow;
    this.link.href = `${location.pathname}?view=3d`;
    if (show) {
      if (this.frame.getAttribute("src") !== this.url) this.frame.src = this.url;
      this.frame.hidden = false;
      this.note.textContent = `viser at ${this.url}`;
    } else {
      this.frame.removeAttribute("src");
      this.frame.hidden = true;
      this.note.textContent = !this.url
        ? "3D view not running (console started with --no-viewer?)"
        : this.software
          ? "(hidden: this browser renders WebGL in software, which would slow the page)"
          : "(hidden)";
    }
  }
}
