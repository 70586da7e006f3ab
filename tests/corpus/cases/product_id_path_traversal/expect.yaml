case: product_id_path_traversal
stage: read
file: BAD_L.IMG
reason: not a product identifier
