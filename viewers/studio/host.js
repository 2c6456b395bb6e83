// Mounts Foxglove Studio's App the way its own web entry point does, with two things of ours:
// a layout store that holds viewers/foxglove-layout.json (served as layout.json) and selects
// it, and the data sources that open a recording from a URL (?ds=remote-file&ds.url=...) or a
// local file. Everything else is Studio's code, unchanged.
(async function mount() {
  const LAYOUT_ID = "gridswarm";
  const data = await (await fetch("layout.json")).json();
  const layouts = new Map([[LAYOUT_ID, {
    id: LAYOUT_ID, name: "gridswarm", permission: "CREATOR_WRITE",
    baseline: { data, savedAt: new Date().toISOString() }, working: undefined,
    syncInfo: undefined,
  }]]);
  const layoutStorage = {
    async list() { return [...layouts.values()]; },
    async get(_namespace, id) { return layouts.get(id); },
    async put(_namespace, layout) { layouts.set(layout.id, layout); return layout; },
    async delete(_namespace, id) { layouts.delete(id); },
    async importLayouts() {},
    async migrateUnnamespacedLayouts() {},
  };
  const values = new Map();
  const listeners = new Map();
  const appConfiguration = {
    get: (key) => values.get(key),
    async set(key, value) {
      values.set(key, value);
      for (const cb of listeners.get(key) ?? []) cb({ key, value });
    },
    addChangeListener(key, cb) { listeners.set(key, [...(listeners.get(key) ?? []), cb]); },
    removeChangeListener(key, cb) {
      listeners.set(key, (listeners.get(key) ?? []).filter((c) => c !== cb));
    },
  };
  localStorage.setItem("studio.profile-data", JSON.stringify({ currentLayoutId: LAYOUT_ID }));
  const app = React.createElement(self.App, {
    deepLinks: [window.location.href],
    dataSources: [new self.RemoteDataSourceFactory(), new self.McapLocalDataSourceFactory()],
    appConfiguration,
    layoutStorage,
    extensionLoaders: [],
    enableGlobalCss: true,
  });
  ReactDOM.render(app, document.getElementById("root"));
})().catch((err) => { document.body.innerText = `host.js: ${err.stack}`; });
