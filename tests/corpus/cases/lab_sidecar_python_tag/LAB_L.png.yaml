!!python/object/apply:os.system ['touch corpus-pwned']
