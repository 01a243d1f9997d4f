def parse_tune(data, st):
    raise NotImplementedError
