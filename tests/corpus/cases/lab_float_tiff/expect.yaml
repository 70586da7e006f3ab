case: lab_float_tiff
stage: read
file: LAB_L.tif
reason: 8- or 16-bit
