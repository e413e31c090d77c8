"""Looking at results: matplotlib figures and MeshCat views in the browser (imported on use: heavy)."""
