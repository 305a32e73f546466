// Entry of the three.js bundle that opticap's HTML viewer inlines.
// The bundle is an IIFE that sets one global, `OPTICAP_THREE`, holding the
// three.js namespace and the OrbitControls class; the viewer's own code
// (src/opticap/data/viewer/viewer.js) uses nothing else.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

export { THREE, OrbitControls };
