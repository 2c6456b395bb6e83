// Screenshot a web page in headless Chromium once it has drawn (DevTools protocol, no packages).
//
//   node --experimental-websocket screenshot.mjs URL OUT.png [WAIT_S] [WIDTHxHEIGHT] [PLOTS.json]
//
// Starts chromium with a fresh profile and a free DevTools port, opens URL, waits WAIT_S seconds
// (default 20) of real time for the page to load its data and draw, saves the PNG, ends chromium.
// With PLOTS.json (a Foxglove Studio page), it then presses every Plot panel's "Download plot
// data as CSV" button and writes what each panel hands over (one CSV text per panel, in page
// order) to PLOTS.json: the data the plots hold, as the app itself exports it. Then WAIT_S is
// the longest wait: it goes on once every panel holds data that no longer changes.

import { spawn } from "node:child_process";
import { mkdtempSync, rmSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const [url, out, waitArg = "20", size = "1600x1000", plotsOut] = process.argv.slice(2);
if (!url || !out) {
  process.stderr.write("usage: screenshot.mjs URL OUT.png [WAIT_S] [WIDTHxHEIGHT]\n");
  process.exit(2);
}
const [width, height] = size.split("x").map(Number);
const profile = mkdtempSync(join(tmpdir(), "gridswarm-chromium-"));
const browser = spawn(
  process.env.CHROMIUM ?? "chromium",
  [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    `--user-data-dir=${profile}`,
    "--remote-debugging-port=0",
    `--window-size=${width},${height}`,
    "about:blank",
  ],
  { stdio: ["ignore", "ignore", "pipe"] },
);

// every blob the page turns into a download URL, kept for EXPORT_PLOTS to read
const KEEP_BLOBS = `(() => {
  const made = URL.createObjectURL.bind(URL);
  window.__blobs = [];
  URL.createObjectURL = (obj) => { window.__blobs.push(obj); return made(obj); };
})();`;
const EXPORT_PLOTS = `(async () => {
  const out = [];
  for (const button of document.querySelectorAll('[title="Download plot data as CSV"]')) {
    const before = window.__blobs.length;
    button.click();
    await new Promise((resolve) => setTimeout(resolve, 200));
    const blob = window.__blobs[before];
    out.push(blob ? await blob.text() : null);
  }
  return out;
})()`;

function devtoolsUrl() {
  return new Promise((resolve, reject) => {
    let buf = "";
    browser.stderr.on("data", (d) => {
      buf += d;
      const m = buf.match(/DevTools listening on (ws:\/\/\S+)/);
      if (m) resolve(m[1]);
    });
    browser.on("exit", (code) => reject(new Error(`chromium exited (${code}): ${buf.slice(-500)}`)));
  });
}

function client(ws) {
  let id = 0;
  const pending = new Map();
  ws.addEventListener("message", (ev) => {
    const msg = JSON.parse(ev.data);
    const p = pending.get(msg.id);
    if (p) {
      pending.delete(msg.id);
      if (msg.error) p.reject(new Error(JSON.stringify(msg.error)));
      else p.resolve(msg.result);
    }
  });
  return (method, params = {}, sessionId = undefined) =>
    new Promise((resolve, reject) => {
      id += 1;
      pending.set(id, { resolve, reject });
      ws.send(JSON.stringify({ id, method, params, sessionId }));
    });
}

async function main() {
  const ws = new WebSocket(await devtoolsUrl());
  await new Promise((resolve) => ws.addEventListener("open", resolve));
  const send = client(ws);
  const { targetId } = await send("Target.createTarget", { url: "about:blank" });
  const { sessionId } = await send("Target.attachToTarget", { targetId, flatten: true });
  await send("Emulation.setDeviceMetricsOverride",
    { width, height, deviceScaleFactor: 1, mobile: false }, sessionId);
  await send("Page.enable", {}, sessionId);
  if (plotsOut) {
    await send("Page.addScriptToEvaluateOnNewDocument", { source: KEEP_BLOBS }, sessionId);
  }
  await send("Page.navigate", { url }, sessionId);
  let plots = null;
  if (plotsOut) {  // ready when every panel holds data and the same as two seconds before
    const end = Date.now() + Number(waitArg) * 1000;
    let last = "";
    while (Date.now() < end) {
      await new Promise((resolve) => setTimeout(resolve, 2000));
      const { result } = await send("Runtime.evaluate",
        { expression: EXPORT_PLOTS, awaitPromise: true, returnByValue: true }, sessionId);
      const now = JSON.stringify(result.value);
      const full = result.value.length > 0 && result.value.every((t) => t && t.includes("\n"));
      plots = result.value;
      if (full && now === last) break;
      last = now;
    }
  } else {
    await new Promise((resolve) => setTimeout(resolve, Number(waitArg) * 1000));
  }
  const { data } = await send("Page.captureScreenshot", { format: "png" }, sessionId);
  writeFileSync(out, Buffer.from(data, "base64"));
  if (plotsOut) writeFileSync(plotsOut, JSON.stringify(plots));
  ws.close();
}

main()
  .then(() => 0, (err) => {
    process.stderr.write(`screenshot.mjs: ${err.message}\n`);
    return 1;
  })
  .then((code) => {
    browser.once("exit", () => {
      // Chromium's helpers may still be writing into the profile as the main process exits
      rmSync(profile, { recursive: true, force: true, maxRetries: 10, retryDelay: 100 });
      process.exit(code);
    });
    browser.kill();
  });
