"""PCA behaviour segmentation: PCA-SVD and PPCA cut clips into behaviour segments and match them."""
