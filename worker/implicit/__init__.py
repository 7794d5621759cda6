"""The image job's learned implicit surface (after seed 001 Sec. 3, small): what the
network sees of a photo and the fitted body (`features`), the network (`net`), its
training data from the bench's clothed anny subjects (`data`), the training script
(`train`), and the surface it gives: marching cubes, the largest component, anny's skin
(`mesh`, `reconstruct`)."""
