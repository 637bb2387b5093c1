"""The paper's figures, drawn from stored results (matplotlib, Agg backend, PNG files).

Each figure function takes plain data (arrays, records) and an output path, and returns the path.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

# =============================================================================== gallery (Fig. 3)
# (gallery plots go here)

# =============================================================================== latent grid (Fig. 1c)
# (latent-grid plots go here)

# =============================================================================== studies (Figs. 8, 9)
# (study plots go here)

# =============================================================================== RCA maps (Fig. 5)
# (rca plots go here)

# =============================================================================== latent maps (Fig. 7)
# (optimizer plots go here)
