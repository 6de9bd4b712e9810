// Gaussian splats for the 3D view (Spark), inlined in the page only when the run has a Gaussian scene.
import { SparkRenderer, SplatMesh } from "@sparkjsdev/spark";

window.MONOCAP_SPLATS = { SparkRenderer, SplatMesh };
