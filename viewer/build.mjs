// `make viewer`: the view bundle (three.js, its glTF loader and orbit controls, view.js) and the splat bundle
// (Spark, using the view bundle's three.js through window.MONOCAP_THREE), both IIFEs for inlining in a page.
import * as esbuild from "esbuild";
import path from "node:path";

const out = process.argv[2] || "../src/monocap/data/viewer"; // `node build.mjs DIR` builds into DIR
const common = { bundle: true, format: "iife", minify: true, legalComments: "none", logLevel: "warning" };
const globalThree = {
  name: "global-three",
  setup(build) {
    build.onResolve({ filter: /^three$/ }, () => ({ path: path.resolve("src/three-global.cjs") }));
  },
};
await esbuild.build({ ...common, entryPoints: ["src/view.js"], outfile: `${out}/view.js` });
await esbuild.build({ ...common, entryPoints: ["src/splats.js"], outfile: `${out}/splats.js`, plugins: [globalThree] });
