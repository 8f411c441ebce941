# Collection through TorchRL's RayCollector (pip install 'marl_restore[ray]'): `workers` Ray actors,
# each with its own env. ray_address: null starts a local Ray; an existing cluster: its address.
defaults:
  - local
backend: ray
workers: 2
