case: product_id_missing
stage: read
file: BAD_L.IMG
reason: PRODUCT_ID
