schema: [unclosed
  : : :
