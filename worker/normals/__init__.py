"""Surface normals of the person's pixels estimated from one frame (seed 000, Sec. 3.3.4):
the crop (`crop.py`), the training renders (`data.py`), the small U-Net (`net.py`), its
training (`train.py`) and its use on a frame (`estimate.py`)."""
