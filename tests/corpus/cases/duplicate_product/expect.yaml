case: duplicate_product
stage: read
file: D2_L.IMG
reason: duplicate product
