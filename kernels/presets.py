"""The bake presets draft, preview and production: every value each one sets, in one table.

Each preset has two parts: "bake", the fields of ``kernels.scene.BakeSettings`` it sets (direct
and sky light, read by ``BakeSettings.preset``), and "indirect", the indirect pass's settings
(read by ``kernels.indirect.resolve_settings``).  The measurements that chose these values are
in docs/tuning-history.md.
"""

from __future__ import annotations

PRESETS = {
    "draft": {
        "bake": dict(shadow_samples=32, emissive_samples=64, sun_shadows="auto", sky_rays=32),
        "indirect": dict(photons=100_000, photons_per_estimate=50, cut_threshold=0.3, texels_per_cluster=16,
                         max_clusters=2000, gather_rays=128, accuracy=0.4, refine_levels=1, shadow_samples=1),
    },
    "preview": {
        "bake": dict(shadow_samples=64, emissive_samples=128, sky_rays=64),
        "indirect": dict(photons=300_000, photons_per_estimate=100, cut_threshold=0.2, texels_per_cluster=12,
                         max_clusters=4000, gather_rays=160, accuracy=0.3, refine_levels=2, shadow_samples=1),
    },
    "production": {
        "bake": dict(shadow_samples=96, emissive_samples=192, sky_rays=256),
        "indirect": dict(photons=500_000, photons_per_estimate=150, cut_threshold=0.1, texels_per_cluster=6,
                         max_clusters=8000, gather_rays=256, accuracy=0.25, refine_levels=1, shadow_samples=1),
    },
}
# Why these values, in a sentence each (the numbers behind them: docs/tuning-history.md):
# - shadow_samples and emissive_samples balance the direct light's noise against the indirect
#   pass's error at the same preset; emitters take twice the shadow rays, and adaptive rays
#   (kernels.direct) make the extra rays cheap where nothing varies.
# - photons and cut_threshold apply only where bounces come from photons (bounce source
#   "photons", or a reflector without a lightmap).
# - texels_per_cluster scales the gather's clusters with the surface baked, max_clusters bounds
#   a large level's gather; gather hits that cannot read the lightmap trace shadow_samples rays
#   per light.
NAMES = tuple(PRESETS)
