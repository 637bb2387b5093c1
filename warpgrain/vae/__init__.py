"""The shape VAE of the paper (Sect. 2.2, Tables 1-2): model, training images, training, latent space.

Import the submodules (they pull in torch): `warpgrain.vae.model`, `warpgrain.vae.data`,
`warpgrain.vae.train`, `warpgrain.vae.latent` (``load_pretrained``, ``subspace_point``, ``s_grid``).
"""
