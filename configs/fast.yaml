# Faster, less accurate homography: ORB instead of SIFT (~10x cheaper per frame; corner error
# ~1 px instead of ~0.25 px on the synthetic benchmark). Everything else as the defaults.
homography:
  feature: orb
  n_features: 1500
