// Shows a glTF baked by Zenith: each material's MOZ_lightmap becomes three.js's lightMap on the
// UV set it names, so a pixel is albedo x lightmap with no scene lights.
//   index.html?model=level.glb[&width=W&height=H&readback=1]
// With readback=1 the page renders once into a float target from the file's first camera and
// writes the linear RGBA pixels (rows from the top, base64 float32) into <pre id="pixels">.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { HDRLoader } from 'three/addons/loaders/HDRLoader.js';

class ZenithLightmap {
  constructor(parser) {
    this.parser = parser;
    this.name = 'MOZ_lightmap';
  }

  async extendMaterialParams(materialIndex, params) {
    const ext = this.parser.json.materials[materialIndex].extensions?.MOZ_lightmap;
    if (!ext) return;
    const extras = ext.extras ?? {};
    let map, intensity = ext.intensity ?? 1;
    if (extras.hdr !== undefined) {  // a Radiance .hdr of the page: E/pi, linear
      const bytes = await this.parser.getDependency('bufferView', extras.hdr);
      const hdr = new HDRLoader().setDataType(THREE.HalfFloatType).parse(bytes);
      map = new THREE.DataTexture(hdr.data, hdr.width, hdr.height, THREE.RGBAFormat, hdr.type);
      map.colorSpace = THREE.LinearSRGBColorSpace;
      intensity = Math.PI;
    } else {  // sRGB of page / range, with pi x range as the intensity
      map = (await this.parser.getDependency('texture', ext.index)).clone();
      map.colorSpace = THREE.SRGBColorSpace;
    }
    map.flipY = false;  // glTF: v = 0 is the image's first row
    map.channel = ext.texCoord ?? 0;
    map.wrapS = THREE.RepeatWrapping;  // lightmap UVs keep their page's offset along u
    map.wrapT = THREE.ClampToEdgeWrapping;
    map.magFilter = map.minFilter = THREE.LinearFilter;
    map.generateMipmaps = false;
    map.needsUpdate = true;
    params.lightMap = map;
    params.lightMapIntensity = intensity;
  }
}

const query = new URLSearchParams(location.search);
const width = Number(query.get('width') ?? innerWidth), height = Number(query.get('height') ?? innerHeight);
const status = document.getElementById('status');
const renderer = new THREE.WebGLRenderer({ antialias: false, alpha: true });
renderer.setSize(width, height);
renderer.toneMapping = THREE.NoToneMapping;
renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
renderer.setClearColor(0x000000, 0);
document.body.appendChild(renderer.domElement);

const loader = new GLTFLoader().register((parser) => new ZenithLightmap(parser));
loader.load(query.get('model') ?? 'level.glb', (gltf) => {
  const scene = gltf.scene;
  const camera = gltf.cameras[0] ?? new THREE.PerspectiveCamera(50, width / height, 0.1, 1000);
  camera.aspect = width / height;
  camera.updateProjectionMatrix();
  if (query.get('readback')) {
    const target = new THREE.WebGLRenderTarget(width, height, { type: THREE.FloatType });
    renderer.setRenderTarget(target);
    renderer.render(scene, camera);
    const pixels = new Float32Array(width * height * 4);
    renderer.readRenderTargetPixels(target, 0, 0, width, height, pixels);
    const rows = new Float32Array(pixels.length);  // GL reads rows from the bottom
    for (let y = 0; y < height; y++) rows.set(pixels.subarray((height - 1 - y) * width * 4, (height - y) * width * 4), y * width * 4);
    const bytes = new Uint8Array(rows.buffer);
    let text = '';
    for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
    const out = document.createElement('pre');
    out.id = 'pixels';
    out.textContent = btoa(text);
    document.body.appendChild(out);
  }
  renderer.setRenderTarget(null);
  renderer.setAnimationLoop(() => renderer.render(scene, camera));
  status.textContent = 'ready';
}, undefined, (error) => { status.textContent = 'error: ' + error; });
