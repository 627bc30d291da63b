"""Networks: the 1D conditional U-Net (drift / velocity / noise predictor), the image encoder, embeddings."""
